"""PnP-RANSAC of 2D-3D matches: the one implementation the engine and the SIFT + PnP baseline use.

``solve_pnp(xyz, uv, camera, PnPOptions(...))`` -> ``PnPSolution`` (or None with the reason):

- ``method="poselib"`` (default): PoseLib's ``estimate_absolute_pose``: P3P in LO-RANSAC, then
  a non-linear refinement (Cauchy loss) of the reprojection error in the camera's own model,
  distortion included (COLMAP models: pixels go in as observed, nothing is undistorted
  first). Deterministic: its RNG is seeded with ``seed`` at every call.
- ``method`` in ``OPENCV_METHODS``: ``cv2.solvePnPRansac`` (USAC MAGSAC++, USAC_FAST,
  USAC_DEFAULT, or classic RANSAC with SQPnP) on the pixels undistorted through the camera
  model into its pinhole equivalent, optionally ``cv2.solvePnPRefineLM`` on the inliers.
  OpenCV's RNG is seeded with ``seed`` before each call.

The threshold is in pixels of the camera in both; the result is the world-to-camera
``T_cam_map`` with the inlier mask of the input matches.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, so3_exp

log = logging.getLogger(__name__)

OPENCV_METHODS = ("magsac", "usac_fast", "usac_default", "ransac")
PNP_METHODS = ("poselib",) + OPENCV_METHODS


@dataclass(frozen=True)
class PnPOptions:
    method: str = "poselib"
    threshold_px: float = 4.0     # inlier reprojection error (pixels)
    min_inliers: int = 12         # fewer -> no pose
    max_iterations: int = 1000    # RANSAC iterations at most
    confidence: float = 0.999     # RANSAC success probability (stopping rule)
    refine: bool = True           # OpenCV: LM on the inliers (PoseLib always refines)
    seed: int = 0

    def __post_init__(self):
        if self.method not in PNP_METHODS:
            raise ValueError(f"unknown PnP method {self.method!r}; valid: {', '.join(PNP_METHODS)}")
        if not (self.threshold_px > 0 and self.max_iterations >= 1 and 0 < self.confidence < 1):
            raise ValueError("PnP threshold_px must be > 0, max_iterations >= 1, confidence in (0, 1)")


@dataclass(frozen=True)
class PnPSolution:
    T_cam_map: Pose
    inliers: np.ndarray  # (N,) bool over the input matches
    num_matches: int

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def solve_pnp(xyz: np.ndarray, uv: np.ndarray, camera: Camera,
              options: PnPOptions = PnPOptions()) -> tuple[PnPSolution | None, str]:
    """PnP-RANSAC of map points ``xyz`` (N, 3) seen at pixels ``uv`` (N, 2) of the (possibly
    distorted) ``camera`` -> (solution or None, "" or why there is none)."""
    xyz = np.ascontiguousarray(xyz, dtype=np.float64).reshape(-1, 3)
    uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(xyz) != len(uv):
        raise ValueError(f"PnP needs one pixel per point, got {len(xyz)} points and {len(uv)} pixels")
    n = len(xyz)
    if n < max(options.min_inliers, 6):
        return None, f"only {n} 2D-3D matches (< {max(options.min_inliers, 6)})"
    if options.method == "poselib":
        sol = _poselib(xyz, uv, camera, options)
    else:
        sol = _opencv(xyz, uv, camera, options)
    if sol is None:
        return None, "PnP-RANSAC found no pose"
    T, inliers = sol
    if not (np.all(np.isfinite(T.R)) and np.all(np.isfinite(T.t))):
        return None, "PnP-RANSAC returned a non-finite pose"
    if inliers.sum() < options.min_inliers:
        return None, f"PnP-RANSAC: {int(inliers.sum())} inliers of {n} matches (< {options.min_inliers})"
    return PnPSolution(T, inliers, n), ""


def camera_dict(camera: Camera) -> dict:
    """The camera as PoseLib (and COLMAP) describe it: model name, size, parameters."""
    return {"model": camera.model, "width": int(camera.width), "height": int(camera.height),
            "params": [float(p) for p in camera.params]}


def _poselib(xyz, uv, camera: Camera, o: PnPOptions):
    try:
        import poselib
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("PoseLib is needed: pip install 'cloudvision-vps[server]'") from exc
    ransac = {"max_reproj_error": float(o.threshold_px), "max_iterations": int(o.max_iterations),
              "min_iterations": int(min(100, o.max_iterations)), "success_prob": float(o.confidence),
              "seed": int(o.seed)}
    pose, info = poselib.estimate_absolute_pose(uv, xyz, camera_dict(camera), ransac, {})
    inliers = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
    if inliers.size != len(xyz) or not inliers.any():
        return None
    return Pose(np.asarray(pose.R, np.float64), np.asarray(pose.t, np.float64)), inliers


def _opencv(xyz, uv, camera: Camera, o: PnPOptions):
    import cv2

    K = camera.K
    rays = camera.unproject(uv)  # undistort through the model, into its pinhole equivalent
    uv_u = np.ascontiguousarray(rays[:, :2] * [K[0, 0], K[1, 1]] + K[:2, 2])
    flags = {"usac_fast": cv2.USAC_FAST, "magsac": cv2.USAC_MAGSAC, "usac_default": cv2.USAC_DEFAULT,
             "ransac": cv2.SOLVEPNP_SQPNP}[o.method]
    cv2.setRNGSeed(int(o.seed))  # the same matches give the same pose, whatever ran before
    try:
        ok, rvec, tvec, idx = cv2.solvePnPRansac(
            xyz, uv_u, K, None, iterationsCount=int(o.max_iterations),
            reprojectionError=float(o.threshold_px), confidence=float(o.confidence), flags=flags)
    except cv2.error as exc:
        log.debug("OpenCV PnP failed: %s", exc)
        return None
    if not ok or idx is None or len(idx) == 0:
        return None
    inliers = np.zeros(len(xyz), bool)
    inliers[np.asarray(idx).reshape(-1)] = True
    if o.refine and inliers.sum() >= 4:
        rvec, tvec = cv2.solvePnPRefineLM(xyz[inliers], uv_u[inliers], K, None, rvec, tvec)
    rvec, tvec = np.asarray(rvec, np.float64).ravel(), np.asarray(tvec, np.float64).ravel()
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None
    return Pose(so3_exp(rvec), tvec), inliers
