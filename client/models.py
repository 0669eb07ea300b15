"""Typed values of the HTTP API (docs/api.md): results, jobs, maps and the pose prior."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from cloudvision_vps.geometry import Pose, skew

__all__ = ["LocalizationResult", "Prior", "MapInfo", "Job", "pose_from_wire", "pose_to_wire"]


def pose_to_wire(T: Pose) -> dict[str, Any]:
    """Pose -> ``{"translation": [x, y, z], "rotation": {"x", "y", "z", "w"}}``."""
    q = T.quat_xyzw()
    return {
        "translation": [float(v) for v in T.t],
        "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


def pose_from_wire(d: Mapping[str, Any], where: str = "pose") -> Pose:
    """The inverse of ``pose_to_wire``; ValueError naming ``where`` on a malformed pose."""
    try:
        t = np.asarray(d["translation"], dtype=np.float64)
        r = d["rotation"]
        q = np.array([r["x"], r["y"], r["z"], r["w"]], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: malformed pose {d!r} ({exc})") from None
    if t.shape != (3,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"{where}: malformed pose {d!r}")
    return Pose.from_quat_xyzw(q, t)


@dataclass(frozen=True)
class Prior:
    """A pose prior: a guess of ``T_map_cam`` with isotropic standard deviations."""

    T_map_cam: Pose
    sigma_t_m: float = 1.0
    sigma_r_deg: float = 10.0

    def __post_init__(self) -> None:
        if not isinstance(self.T_map_cam, Pose):
            raise TypeError(f"Prior.T_map_cam must be a Pose, got {type(self.T_map_cam).__name__}")
        for name in ("sigma_t_m", "sigma_r_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Prior.{name} must be a positive number, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return {
            **pose_to_wire(self.T_map_cam),
            "sigma_translation_m": float(self.sigma_t_m),
            "sigma_rotation_deg": float(self.sigma_r_deg),
        }


@dataclass(frozen=True)
class Job:
    """An ingest job (``GET /v1/jobs/{job_id}``)."""

    job_id: str
    kind: str
    map_id: str
    state: str  # "queued" | "running" | "succeeded" | "failed"
    progress: float = 0.0
    message: str = ""
    created_at: Any = None
    updated_at: Any = None

    @property
    def done(self) -> bool:
        return self.state in ("succeeded", "failed")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Job":
        try:
            return cls(
                job_id=str(d["job_id"]), kind=str(d.get("kind", "ingest")),
                map_id=str(d["map_id"]), state=str(d["state"]),
                progress=float(d.get("progress") or 0.0), message=str(d.get("message") or ""),
                created_at=d.get("created_at"), updated_at=d.get("updated_at"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed job in server answer: {exc!r} in {dict(d)!r}") from None


@dataclass(frozen=True)
class MapInfo:
    """A stored map (``GET /v1/maps/{map_id}``); ``bounds_min``/``bounds_max`` are (3,)."""

    map_id: str
    name: str
    state: str  # "ingesting" | "ready" | "failed" | "unhealthy"
    created_at: Any = None
    num_points: int = 0
    num_images: int = 0
    bounds_min: tuple[float, float, float] | None = None
    bounds_max: tuple[float, float, float] | None = None
    metadata: dict = field(default_factory=dict)
    message: str = ""

    @property
    def ready(self) -> bool:
        return self.state == "ready"

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MapInfo":
        try:
            bounds = d.get("bounds") or {}
            lo, hi = bounds.get("min"), bounds.get("max")
            return cls(
                map_id=str(d["map_id"]), name=str(d.get("name") or ""), state=str(d["state"]),
                created_at=d.get("created_at"), num_points=int(d.get("num_points") or 0),
                num_images=int(d.get("num_images") or 0),
                bounds_min=tuple(float(v) for v in lo) if lo is not None else None,
                bounds_max=tuple(float(v) for v in hi) if hi is not None else None,
                metadata=dict(d.get("metadata") or {}), message=str(d.get("message") or ""),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed map in server answer: {exc!r} in {dict(d)!r}") from None


def _ros_covariance(T_map_cam: Pose, cov_left: np.ndarray) -> np.ndarray:
    """SE(3) left-perturbation covariance -> ROS ``PoseWithCovariance`` covariance.

    The API's δ acts as ``exp(δ) · T``; to first order the camera centre moves by
    ``δv + δw × t`` and the rotation by ``exp(δw) · R``. ROS takes the position error additive
    in the parent frame and the rotation about the parent's fixed axes, so
    ``Σ_ros = J Σ Jᵀ`` with ``J = [[I, -[t]×], [0, I]]``.
    """
    J = np.eye(6)
    J[:3, 3:] = -skew(T_map_cam.t)
    return J @ cov_left @ J.T


@dataclass(frozen=True)
class LocalizationResult:
    """The answer of ``localize``.

    ``T_map_cam`` (camera-to-map; its translation is the camera centre) and ``covariance``
    ((6, 6) float64 over (x, y, z, rot_x, rot_y, rot_z), left perturbation
    ``T_true = exp(δ) · T_map_cam``) are None when ``status == "not_localized"``.
    """

    status: str
    T_map_cam: Pose | None
    covariance: np.ndarray | None
    confidence: float
    references: list[str]
    num_points: int
    timings_ms: dict[str, float]
    request_id: str
    map_id: str
    timestamp: float | None = None
    message: str = ""
    #: with a localized pose whose verdict was ambiguous (another place as well supported; the
    #: confidence is then <= 0.5, so only a request with ``min_confidence`` <= 0.5 gets one):
    #: that other place's pose, for a filter that can tell them apart; else None
    T_map_cam_alternative: Pose | None = None

    @property
    def localized(self) -> bool:
        return self.status == "localized" and self.T_map_cam is not None

    @property
    def matrix(self) -> np.ndarray | None:
        """``T_map_cam`` as a (4, 4) float64 matrix, or None when not localized."""
        return None if self.T_map_cam is None else self.T_map_cam.matrix()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "LocalizationResult":
        try:
            status = str(d["status"])
            T = d.get("T_map_cam")
            pose = pose_from_wire(T, "T_map_cam") if T is not None else None
            cov = d.get("covariance")
            cov = None if cov is None else np.asarray(cov, dtype=np.float64).reshape(6, 6)
            ts = d.get("timestamp")
            alt = d.get("T_map_cam_alternative")
            return cls(
                status=status, T_map_cam=pose, covariance=cov,
                confidence=float(d.get("confidence") or 0.0),
                references=[str(r) for r in d.get("references") or []],
                num_points=int(d.get("num_points") or 0),
                timings_ms={str(k): float(v) for k, v in (d.get("timings_ms") or {}).items()},
                request_id=str(d.get("request_id") or ""), map_id=str(d.get("map_id") or ""),
                timestamp=None if ts is None else float(ts), message=str(d.get("message") or ""),
                T_map_cam_alternative=None if alt is None
                else pose_from_wire(alt, "T_map_cam_alternative"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed localization result: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """The wire (JSON) form, as the server sent it: ``from_dict(r.to_dict()) == r``
        up to float formatting."""
        return {
            "status": self.status, "request_id": self.request_id, "map_id": self.map_id,
            "timestamp": self.timestamp,
            "T_map_cam": None if self.T_map_cam is None else pose_to_wire(self.T_map_cam),
            "covariance": None if self.covariance is None
            else [float(v) for v in self.covariance.reshape(-1)],
            "confidence": self.confidence, "references": list(self.references),
            "num_points": self.num_points, "timings_ms": dict(self.timings_ms),
            "message": self.message,
            "T_map_cam_alternative": None if self.T_map_cam_alternative is None
            else pose_to_wire(self.T_map_cam_alternative),
        }

    def to_ros(self, frame_id: str = "map", T_base_cam: Pose | None = None) -> dict[str, Any]:
        """A dict shaped like ``geometry_msgs/PoseWithCovarianceStamped``.

        The pose is the camera's optical frame in ``frame_id``, or with ``T_base_cam`` (the
        camera's mounting: camera optical frame -> robot base, e.g. the static tf
        ``base_link`` <- ``camera_optical_frame``) the robot base's pose
        ``T_map_base = T_map_cam · T_base_cam⁻¹``, what ``robot_localization`` / AMCL-style
        consumers expect. The covariance needs no other change: the API's perturbation acts
        on the left (in the map frame), so it is the same for the base as for the camera.

        The stamp is the echoed image timestamp (zero when none was sent). The covariance is
        converted to ROS's convention (position additive in ``frame_id``, rotation about its
        fixed axes), row-major, 36 numbers. Raises ValueError when not localized.
        """
        if not self.localized:
            raise ValueError(f"no pose to convert: status is {self.status!r} ({self.message})")
        T = self.T_map_cam
        assert T is not None
        if T_base_cam is not None:
            if not isinstance(T_base_cam, Pose):
                raise TypeError(f"T_base_cam must be a Pose, got {type(T_base_cam).__name__}")
            T = T @ T_base_cam.inverse()  # T_map_base
        q = T.quat_xyzw()
        sec, nanosec = 0, 0
        if self.timestamp is not None:
            sec = int(math.floor(self.timestamp))
            nanosec = min(int(round((self.timestamp - sec) * 1e9)), 999_999_999)
        cov = np.zeros((6, 6)) if self.covariance is None else _ros_covariance(T, self.covariance)
        return {
            "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id},
            "pose": {
                "pose": {
                    "position": {"x": float(T.t[0]), "y": float(T.t[1]), "z": float(T.t[2])},
                    "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]),
                                    "w": float(q[3])},
                },
                "covariance": [float(v) for v in cov.reshape(-1)],
            },
        }
