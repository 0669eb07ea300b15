"""How well the recording's poses agree with its own range data: the map's pose noise.

``pose_consistency(recording, T_world_cam, T_world_lidar, database, spacing)``: each sampled
database frame's range data (its depth back-projected, or its LiDAR scan), placed at its given
pose, is registered (open3d point-to-plane ICP) against the range data of the frames around it
in the recording (``WINDOW`` frames either side, not the frame itself nor its ``NEAR`` closest),
also at their given poses. The correction ``dT`` (map frame) moves the frame's camera centre by
``dc`` and turns it by the rotation vector ``dphi`` (map axes). Their second moment ``E[x x^T]``
over the frames, ``x = (dc, dphi)`` (m, rad), is the map's pose noise: a pose localized against
these frames inherits their errors, so the engine adds it to a result's covariance (engine
README, "Covariance"). A motion capture read a few milliseconds off the image time, a depth
camera slightly off its colour camera, drifting odometry all show here; exact poses leave the
range sensor's noise only (sub-millimetre on the synthetic worlds).
"""
from __future__ import annotations

import logging
import time

import numpy as np

from cloudvision_vps.geometry import Pose, so3_log

from ..readers.recording import Recording
from .depth import depth_to_points
from .poses import depth_poses

log = logging.getLogger(__name__)

MAX_FRAMES = 40      # database frames registered (evenly spaced): enough for a 6x6 moment
WINDOW = 20          # neighbours taken from this many recording frames either side ...
NEAR = 2             # ... except the frame's closest ones (their errors are the frame's own)
TARGET_STEP = 2      # every 2nd neighbour
DEPTH_POINTS = 19_200  # depth pixels kept per image (every 4th per direction at 640x480)
MIN_FITNESS = 0.5    # share of the frame's points within the fine distance of the neighbours
MIN_POINTS = 500
#: a correction this many times the median one (translation or rotation) is a registration
#: that slid along a degenerate surface, not a pose error (on the synthetic office 4 of 40,
#: 7.7-37x the median rotation; the largest of tum-fr1-rpy's 40 is 3.2x); the median is
#: taken as at least 5 % of the voxel and 0.05 deg (exact poses: the registration's noise)
OUTLIER_RATIO = 6.0


def _range_points(rec: Recording, i: int, T_world_depth: list[Pose | None],
                  T_world_lidar: list[Pose] | None) -> np.ndarray:
    """Frame ``i``'s range data in the map frame, (N, 3) float64 (depth: placed at
    ``T_world_depth``, ``poses.depth_poses``, as the map's own points are)."""
    f = rec.frames[i]
    if f.lidar is not None and T_world_lidar is not None:
        pts, _ = f.lidar.load()
        return T_world_lidar[i].transform(np.asarray(pts, np.float64))
    cam = f.depth.camera
    stride = max(1, int(round(np.sqrt(cam.width * cam.height / DEPTH_POINTS))))
    pts, _ = depth_to_points(f.depth.load(), cam, 0.01, stride=stride)
    return T_world_depth[i].transform(np.asarray(pts, np.float64))


def _register(o3d, src: np.ndarray, tgt: np.ndarray, spacing: float):
    """Point-to-plane ICP of ``src`` onto ``tgt`` (both map frame), coarse then fine. The fine
    distance is 0.75 voxel, or 3 point spacings of the neighbours where they are sparser
    (range data of far surfaces)."""
    fine = spacing / 2
    t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt)).voxel_down_sample(fine)
    gap = float(np.median(np.asarray(t.compute_nearest_neighbor_distance()))) if len(t.points) else fine
    near = max(1.5 * fine, 3.0 * gap)
    t.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=max(5 * fine, 2 * near), max_nn=30))
    s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src)).voxel_down_sample(fine)
    p2l = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    reg = o3d.pipelines.registration.registration_icp(s, t, max(5 * fine, 2 * near), np.eye(4), p2l)
    return o3d.pipelines.registration.registration_icp(s, t, near, reg.transformation, p2l)


def pose_consistency(rec: Recording, T_world_cam: list[Pose], T_world_lidar: list[Pose] | None,
                     database: list[int], spacing: float, depth_time_offset: float | None = None
                     ) -> dict | None:
    """The map's pose noise (module doc), or None for a recording without per-frame range
    data. ``spacing``: the map's voxel (m); the registration runs at half of it.
    ``depth_time_offset``: where depth is placed (``poses.depth_poses``), as in the map.

    -> ``{"covariance": 6x6 (m, rad; camera centre then rotation, map axes), "rms_t_m",
    "rms_r_deg", "median_t_m", "median_r_deg", "frames", "skipped", "outliers" (names of the
    registrations left out, ``OUTLIER_RATIO``), "seconds", "corrections": {image name: [dc (3),
    dphi (3)]}}``."""
    if rec.kind not in ("depth", "lidar") or len(rec.frames) < 2 * NEAR + 2 or not database:
        return None
    import open3d as o3d

    t0 = time.perf_counter()
    picked = [database[int(round(k))] for k in np.linspace(0, len(database) - 1,
                                                           min(MAX_FRAMES, len(database)))]
    picked = sorted(set(picked))
    cache: dict[int, np.ndarray] = {}
    T_world_depth = depth_poses(rec, T_world_cam, depth_time_offset) if rec.kind == "depth" else []

    def points(i: int) -> np.ndarray:
        if i not in cache:
            cache[i] = _range_points(rec, i, T_world_depth, T_world_lidar)
        return cache[i]

    corrections, skipped = {}, 0
    for i in picked:
        near = [k for k in range(max(0, i - WINDOW), min(len(rec.frames), i + WINDOW + 1), TARGET_STEP)
                if abs(k - i) > NEAR and not (rec.frames[k].lidar is not None and
                                              rec.frames[k].lidar.same_scan(rec.frames[i].lidar))]
        src = points(i)
        if not near or len(src) < MIN_POINTS:
            skipped += 1
            continue
        reg = _register(o3d, src, np.concatenate([points(k) for k in near]), spacing)
        if reg.fitness < MIN_FITNESS:
            skipped += 1
            continue
        dT = Pose.from_matrix(np.asarray(reg.transformation), check=False)
        c = T_world_cam[i].t
        dc = dT.transform(c[None])[0] - c
        corrections[rec.frames[i].name] = np.concatenate([dc, so3_log(dT.R)])
        for k in [k for k in cache if k < i - WINDOW]:
            del cache[k]  # frames behind the window: not needed again
    if not corrections:
        return None
    x = np.array(list(corrections.values()))
    t_m, r_deg = np.linalg.norm(x[:, :3], axis=1), np.degrees(np.linalg.norm(x[:, 3:], axis=1))
    keep = ((t_m <= OUTLIER_RATIO * max(np.median(t_m), 0.05 * spacing)) &  # floors: the
            (r_deg <= OUTLIER_RATIO * max(np.median(r_deg), 0.05)))  # registration's own noise
    outliers = [name for name, k in zip(corrections, keep) if not k]
    x, t_m, r_deg = x[keep], t_m[keep], r_deg[keep]
    out = {"covariance": (x.T @ x / len(x)).tolist(),
           "rms_t_m": float(np.sqrt(np.mean(t_m ** 2))), "rms_r_deg": float(np.sqrt(np.mean(r_deg ** 2))),
           "median_t_m": float(np.median(t_m)), "median_r_deg": float(np.median(r_deg)),
           "frames": len(x), "skipped": skipped, "outliers": outliers,
           "seconds": round(time.perf_counter() - t0, 3),
           "corrections": {k: [round(float(v), 7) for v in x_] for k, x_ in corrections.items()}}
    log.info("pose consistency: %d frames, RMS %.1f mm / %.2f deg (%d skipped, %d outliers, %.0f s)",
             out["frames"], 1e3 * out["rms_t_m"], out["rms_r_deg"], skipped, len(outliers),
             out["seconds"])
    return out

