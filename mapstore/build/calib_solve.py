"""Joint robust least squares for the database camera: intrinsics, one extrinsic correction
shared by all database images, and the 3-D points of the feature tracks held to the map.

Unknowns
    intrinsics ``(fx, fy, cx, cy, k1, k2, p1, p2, k3)`` (OpenCV / COLMAP ``OPENCV`` /
    ``FULL_OPENCV`` distortion; the subset ``free`` is estimated, the rest stays as given);
    ``Delta = (w, d)`` (rotation vector, translation) with ``T_map_cam_new = T_map_cam @ Delta``,
    what an error in the camera-to-depth or camera-to-LiDAR extrinsic does (the map points,
    placed through the range sensor, do not move); one 3-D point per track.
Residuals
    reprojection of each track's point into every database image observing it (px), and the
    distance of the point to the plane fitted to the map points around it (in units of
    ``sigma_plane`` metres, so 1 unit ~ 1 px): the map fixes where along the rays a point lies,
    so the extrinsic and the focal length cannot trade against the depth. Weak priors on the
    camera parameters keep near-degenerate directions (a principal-point shift vs a rotation)
    from wandering; they are ~1000 times weaker than the data.
Solver
    variable projection: scipy ``least_squares`` (trust region, Cauchy loss, numeric
    Jacobian) over the camera parameters only; every evaluation re-triangulates all track
    points for those parameters (batched 3x3 Gauss-Newton per track, warm-started). Solving
    the points jointly in one sparse problem (scipy's bundle-adjustment recipe) stalled on
    this problem: from the recorded calibration the points did not slide along their planes
    and the camera barely moved (measured: 9.2 px left at the true calibration).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Camera, so3_exp

INTR = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
NG = len(INTR) + 6  # intrinsics + Delta (w (3), d (3))


def intrinsics_of(cam: Camera) -> np.ndarray:
    """(9,) in INTR order from any radial/pinhole model; fisheye / rational models refused."""
    p = cam.params
    m = cam.model
    if m in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        k = list(p[3:]) + [0.0] * (2 - len(p[3:]))
        return np.array([p[0], p[0], p[1], p[2], k[0], k[1], 0, 0, 0], float)
    if m == "PINHOLE":
        return np.r_[p, np.zeros(5)]
    if m == "OPENCV":
        return np.r_[p, 0.0]
    if m == "FULL_OPENCV" and not np.any(p[9:12]):
        return np.r_[p[:8], p[8]]
    raise ValueError(f"calibration refinement supports pinhole/radial/OpenCV cameras, not {m} "
                     f"{'with k4..k6' if m == 'FULL_OPENCV' else ''}".strip())


def camera_of(intr: np.ndarray, width: int, height: int) -> Camera:
    """OPENCV camera, FULL_OPENCV when k3 is not zero."""
    if intr[8] != 0:
        return Camera("FULL_OPENCV", width, height, np.r_[intr[:8], intr[8], 0, 0, 0])
    return Camera("OPENCV", width, height, intr[:8])


def project(intr: np.ndarray, Xc: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) -> pixels (N, 2) (z clipped at 1 mm)."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intr
    z = np.maximum(Xc[:, 2], 1e-3)
    x, y = Xc[:, 0] / z, Xc[:, 1] / z
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], -1)


@dataclass
class Problem:
    """Fixed data of one solve: observations, the images' recorded world-to-camera poses,
    the tracks' map planes and the parameterisation."""

    R_cam_map: np.ndarray   # (n, 3, 3)
    t_cam_map: np.ndarray   # (n, 3)
    image: np.ndarray       # (M,)
    track: np.ndarray       # (M,)
    uv: np.ndarray          # (M, 2)
    plane_p: np.ndarray     # (T, 3) point on the plane (NaN: no plane for that track)
    plane_n: np.ndarray     # (T, 3) unit normal
    g0: np.ndarray          # (NG,) start: intrinsics + zero Delta
    free: np.ndarray        # indices into the NG global parameters
    sigma_plane: float
    prior_sigma: np.ndarray  # (NG,)
    scale: float = 1.5       # px, Cauchy scale of the point triangulation

    @property
    def num_tracks(self) -> int:
        return len(self.plane_p)

    def predict(self, g: np.ndarray, X: np.ndarray) -> np.ndarray:
        """(M, 2) predicted pixels of the observations."""
        Xc = np.einsum("mij,mj->mi", self.R_cam_map[self.image], X[self.track]) + self.t_cam_map[self.image]
        Rd = so3_exp(g[9:12])
        return project(g[:9], (Xc - g[12:15]) @ Rd)  # R_d^T (Xc - d), row-vector form

    def triangulate(self, g: np.ndarray, X: np.ndarray, iterations: int = 6) -> np.ndarray:
        """The tracks' points (T, 3) that minimise their own robust reprojection + plane cost
        for the parameters ``g``: batched Gauss-Newton (3x3 per track, numeric Jacobian,
        Cauchy weights), from ``X``."""
        X = X.copy()
        T, M = self.num_tracks, len(self.image)
        has = np.isfinite(self.plane_p[:, 0])
        n = np.where(has[:, None], self.plane_n, 0.0)
        p = np.where(has[:, None], self.plane_p, 0.0)
        h = 1e-5
        for _ in range(iterations):
            r = self.predict(g, X) - self.uv                                   # (M, 2)
            J = np.stack([(self.predict(g, X + h * np.eye(3)[k]) - self.uv - r) / h
                          for k in range(3)], -1)                               # (M, 2, 3)
            w = 1.0 / (1.0 + (np.einsum("mi,mi->m", r, r) / self.scale ** 2))    # Cauchy IRLS
            JJ = (w[:, None, None] * np.einsum("mki,mkj->mij", J, J)).reshape(M, 9)
            Jr = w[:, None] * np.einsum("mki,mk->mi", J, r)
            H = np.stack([np.bincount(self.track, JJ[:, k], T) for k in range(9)], -1).reshape(T, 3, 3)
            b = np.stack([np.bincount(self.track, Jr[:, k], T) for k in range(3)], -1)
            rp = np.einsum("ti,ti->t", n, X - p) / self.sigma_plane
            H += np.einsum("ti,tj->tij", n, n) / self.sigma_plane ** 2
            b += n * (rp / self.sigma_plane)[:, None]
            H += (1e-9 + 1e-6 * np.trace(H, axis1=1, axis2=2))[:, None, None] * np.eye(3)
            dX = np.linalg.solve(H, b[..., None])[..., 0]
            X -= dX
            if np.abs(dX).max(initial=0) < 1e-6:
                break
        return X

    def residuals(self, g: np.ndarray, X: np.ndarray) -> np.ndarray:
        r_obs = (self.predict(g, X) - self.uv).ravel()
        has = np.isfinite(self.plane_p[:, 0])
        r_pl = np.einsum("ij,ij->i", self.plane_n[has], X[has] - self.plane_p[has]) / self.sigma_plane
        r_pr = (g[self.free] - self.g0[self.free]) / self.prior_sigma[self.free]
        return np.concatenate([r_obs, r_pl, r_pr])


def solve(pb: Problem, g: np.ndarray, X: np.ndarray, scale_px: float, max_nfev: int = 40):
    """Variable projection: the camera parameters by robust least squares (scipy, Cauchy),
    every evaluation with the track points re-triangulated for those parameters (from ``X``).
    -> (g (NG,), X (T, 3), per-observation pixel error (M,))."""
    from scipy.optimize import least_squares

    pb.scale = scale_px
    X = pb.triangulate(g, X, iterations=10)
    if len(pb.free):
        def fun(xf):
            gg = pb.g0.copy()
            gg[pb.free] = xf
            return pb.residuals(gg, pb.triangulate(gg, X, iterations=3))

        sol = least_squares(fun, g[pb.free], method="trf", loss="cauchy", f_scale=scale_px,
                            x_scale="jac", diff_step=1e-6, max_nfev=max_nfev)
        g = pb.g0.copy()
        g[pb.free] = sol.x
        X = pb.triangulate(g, X, iterations=10)
    err = np.linalg.norm(pb.predict(g, X) - pb.uv, axis=1)
    return g, X, err


def fit_planes(points_tree, points: np.ndarray, X: np.ndarray, radius: float, k: int = 16):
    """Plane (centroid, normal) of the map points within ``radius`` of each X (NaN where
    there are fewer than 6 or they are not planar: an edge, a corner, clutter)."""
    P = np.full((len(X), 3), np.nan)
    N = np.full((len(X), 3), np.nan)
    dist, idx = points_tree.query(X, k=k, distance_upper_bound=radius)
    for m in range(len(X)):
        sel = idx[m][np.isfinite(dist[m])]
        if len(sel) < 6:
            continue
        Q = points[sel]
        c = Q.mean(0)
        _, s, Vt = np.linalg.svd(Q - c, full_matrices=False)
        if s[2] > 0.3 * s[1]:
            continue
        P[m], N[m] = c, Vt[2]
    return P, N
