"""Rigid transforms in SE(3).

A pose named ``T_a_b`` maps points from frame ``b`` into frame ``a``:
``p_a = T_a_b.transform(p_b)``, and composition chains frames: ``T_a_b @ T_b_c == T_a_c``.

Tangent vectors are ordered ``(v_x, v_y, v_z, w_x, w_y, w_z)`` (translation first, like the
covariance of ``geometry_msgs/PoseWithCovariance``). Perturbations are applied on the left:
``Pose.exp(xi) @ T``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .so3 import quat_xyzw_to_rotmat, rotmat_to_quat_xyzw, skew, so3_exp, so3_log


def _left_jacobian(omega: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian V(omega) (3, 3), with ``t = V @ v`` in the SE(3) exponential."""
    theta = float(np.linalg.norm(omega))
    K = skew(omega)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * K + (K @ K) / 6.0
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * K
        + (theta - np.sin(theta)) / theta**3 * (K @ K)
    )


@dataclass(frozen=True)
class Pose:
    """A rigid transform: rotation ``R`` (3, 3) float64 and translation ``t`` (3,) float64."""

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        R = np.array(self.R, dtype=np.float64)
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"Pose needs R (3, 3) and t (3,), got {R.shape} and {t.shape}")
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError("Pose has non-finite entries")
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def identity(cls) -> "Pose":
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_Rt(cls, R: np.ndarray, t: np.ndarray, check: bool = True, atol: float = 1e-5) -> "Pose":
        """From a rotation matrix and a translation; ``check`` verifies R is in SO(3)."""
        R = np.asarray(R, dtype=np.float64)
        if check:
            if R.shape != (3, 3):
                raise ValueError(f"R must be (3, 3), got {R.shape}")
            err = np.abs(R @ R.T - np.eye(3)).max()
            if not np.isfinite(err) or err > atol or np.linalg.det(R) <= 0:
                raise ValueError(
                    f"R is not a rotation (max |R R^T - I| = {err:.2e}, det = {np.linalg.det(R):.4f})"
                )
        return cls(R, t)

    @classmethod
    def from_matrix(cls, T: np.ndarray, check: bool = True, atol: float = 1e-5) -> "Pose":
        """From a (4, 4) or (3, 4) homogeneous matrix."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape not in ((4, 4), (3, 4)):
            raise ValueError(f"pose matrix must be (4, 4) or (3, 4), got {T.shape}")
        if T.shape == (4, 4) and check and not np.allclose(T[3], [0, 0, 0, 1], atol=atol):
            raise ValueError(f"last row of a pose matrix must be [0, 0, 0, 1], got {T[3].tolist()}")
        return cls.from_Rt(T[:3, :3], T[:3, 3], check=check, atol=atol)

    @classmethod
    def from_quat_xyzw(cls, q_xyzw: np.ndarray, t: np.ndarray) -> "Pose":
        """From a quaternion (x, y, z, w) (normalised here) and a translation."""
        return cls(quat_xyzw_to_rotmat(q_xyzw), t)

    @classmethod
    def exp(cls, xi: np.ndarray) -> "Pose":
        """SE(3) exponential of a tangent vector (6,) = (v, w)."""
        xi = np.asarray(xi, dtype=np.float64).reshape(-1)
        if xi.shape != (6,):
            raise ValueError(f"xi must be (6,), got {xi.shape}")
        v, w = xi[:3], xi[3:]
        return cls(so3_exp(w), _left_jacobian(w) @ v)

    # ----------------------------------------------------------------- accessors
    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    def quat_xyzw(self) -> np.ndarray:
        """Rotation as a unit quaternion (x, y, z, w) with w >= 0."""
        return rotmat_to_quat_xyzw(self.R)

    def log(self) -> np.ndarray:
        """SE(3) logarithm: tangent vector (6,) = (v, w) with ``Pose.exp(T.log()) == T``."""
        w = so3_log(self.R)
        v = np.linalg.solve(_left_jacobian(w), self.t)
        return np.concatenate([v, w])

    # ----------------------------------------------------------------- operations
    def inverse(self) -> "Pose":
        return Pose(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other: "Pose") -> "Pose":
        if not isinstance(other, Pose):
            return NotImplemented
        return Pose(self.R @ other.R, self.R @ other.t + self.t)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Apply to points (N, 3) (any float dtype) -> (N, 3) float64."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {p.shape}")
        return p @ self.R.T + self.t

    def interpolate(self, other: "Pose", alpha: float) -> "Pose":
        """Pose at fraction ``alpha`` from self (0) to other (1) along the geodesic.

        Rotation by slerp, translation linearly (the usual choice for trajectories: the
        camera centre moves on the straight line between samples).
        """
        dR = so3_exp(alpha * so3_log(self.R.T @ other.R))
        return Pose(self.R @ dR, (1.0 - alpha) * self.t + alpha * other.t)

    def adjoint(self) -> np.ndarray:
        """(6, 6) adjoint for (v, w) tangents: ``T @ exp(xi) @ T^-1 == exp(Ad_T @ xi)``."""
        A = np.zeros((6, 6))
        A[:3, :3] = self.R
        A[:3, 3:] = skew(self.t) @ self.R
        A[3:, 3:] = self.R
        return A

    def distance(self, other: "Pose") -> tuple[float, float]:
        """(translation distance, rotation angle in degrees) between two poses."""
        from .so3 import rotation_angle_deg

        return float(np.linalg.norm(self.t - other.t)), float(rotation_angle_deg(self.R, other.R))

    def __repr__(self) -> str:
        q = self.quat_xyzw()
        return (
            f"Pose(t=[{self.t[0]:.4f}, {self.t[1]:.4f}, {self.t[2]:.4f}], "
            f"q_xyzw=[{q[0]:.4f}, {q[1]:.4f}, {q[2]:.4f}, {q[3]:.4f}])"
        )


def interpolate_poses(times: np.ndarray, poses: list[Pose], t_query: np.ndarray) -> list[Pose]:
    """Interpolate a trajectory sampled at sorted ``times`` (N,) at ``t_query`` (M,).

    Queries outside [times[0], times[-1]] raise ValueError (no extrapolation).
    """
    times = np.asarray(times, dtype=np.float64)
    t_query = np.atleast_1d(np.asarray(t_query, dtype=np.float64))
    if len(times) != len(poses) or len(times) == 0:
        raise ValueError(f"need as many times as poses (got {len(times)} and {len(poses)})")
    if np.any(np.diff(times) <= 0):
        raise ValueError("trajectory times must be strictly increasing")
    if np.any(t_query < times[0] - 1e-9) or np.any(t_query > times[-1] + 1e-9):
        raise ValueError(
            f"query times must lie in [{times[0]}, {times[-1]}], got [{t_query.min()}, {t_query.max()}]"
        )
    out = []
    for tq in t_query:
        i = int(np.clip(np.searchsorted(times, tq, side="right") - 1, 0, len(times) - 1))
        if i == len(times) - 1:
            out.append(poses[-1])
            continue
        a = (tq - times[i]) / (times[i + 1] - times[i])
        out.append(poses[i].interpolate(poses[i + 1], float(a)))
    return out
