"""Pose sources: the recording's own (given) poses, or LiDAR odometry with kiss-icp; where a
frame's depth is placed (``depth_poses``); trajectory errors against a reference.

kiss-icp estimates ``T_lidar0_lidar`` per scan. The map frame is anchored at the first scan:
if the recording gives a pose for frame 0 the estimate is expressed in that world frame
(``T_world_lidar0 @ T_lidar0_lidar``), else the first LiDAR frame is the map frame. Camera
poses are the LiDAR poses interpolated on SE(3) at the image timestamps, moved through the
extrinsic: ``T_world_cam(t_img) = T_world_lidar(t_img) @ inv(T_cam_lidar)``.
"""
from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Pose, interpolate_poses

from ..readers.recording import Recording, RecordingError

log = logging.getLogger(__name__)


def kiss_icp_poses(
    recording: Recording, max_range: float | None = None, min_range: float = 0.0,
    voxel_size: float | None = None, initial_threshold: float | None = None,
    progress: bool = False,
) -> list[Pose]:
    """-> T_world_lidar (one per frame) estimated by kiss-icp from the frames' scans.

    Defaults follow kiss-icp (voxel = max range / 100, max range = the first scan's 99.5th
    range percentile when not given) except the initial correspondence threshold, which is
    scaled to the scene: kiss-icp's 2 m suits cars; ``max_range / 20`` (0.3 m in a room with
    6 m range) keeps the first registrations from being pulled toward zero motion."""
    try:
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP
    except ImportError:
        raise ImportError("kiss-icp is needed for --poses kiss-icp: pip install 'cloudvision-vps[mapping]'") from None
    if recording.kind != "lidar":
        raise RecordingError(recording.source, "kiss-icp needs LiDAR scans in every frame")
    scans = [f.lidar.load() for f in recording.frames[:1]]
    rng = float(np.percentile(np.linalg.norm(scans[0][0], axis=1), 99.5))
    config = load_config(None)
    config.data.max_range = float(max_range or rng)
    config.data.min_range = float(min_range)
    config.data.deskew = False  # scans carry no per-point timestamps
    if voxel_size:
        config.mapping.voxel_size = float(voxel_size)
    else:
        config.mapping.voxel_size = config.data.max_range / 100.0
    config.adaptive_threshold.initial_threshold = float(
        initial_threshold or min(2.0, config.data.max_range / 20.0))
    config.registration.max_num_threads = 1
    odo = KissICP(config)
    frames = recording.frames
    it = range(len(frames))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="kiss-icp", unit="scan", leave=False)
    T_l0_l = []
    for i in it:
        if i and frames[i].lidar.same_scan(frames[i - 1].lidar):
            T_l0_l.append(T_l0_l[-1])  # the same scan in another camera's frame
            continue
        pts, _ = frames[i].lidar.load()
        if len(pts) == 0:
            raise RecordingError(frames[i].lidar.source, "scan is empty")
        odo.register_frame(pts.astype(np.float64), np.zeros(len(pts)))
        T_l0_l.append(Pose.from_matrix(odo.last_pose, check=False))
    anchor = frames[0].lidar.T_world_lidar or Pose.identity()
    log.info("kiss-icp: %d scans, voxel %.3f m, max range %.1f m", len(frames),
             config.mapping.voxel_size, config.data.max_range)
    return [anchor @ T for T in T_l0_l]


def camera_poses_from_lidar(recording: Recording, T_world_lidar: list[Pose]) -> list[Pose]:
    """Camera poses at the image timestamps from LiDAR poses at the scan timestamps."""
    frames = recording.frames
    ts = np.array([f.lidar.timestamp if f.lidar.timestamp is not None else np.nan for f in frames])
    ti = np.array([f.timestamp if f.timestamp is not None else np.nan for f in frames])
    out = []
    if np.any(np.isnan(ts)) or np.any(np.isnan(ti)) or len(frames) < 2:
        return [T @ f.lidar.T_cam_lidar.inverse() for T, f in zip(T_world_lidar, frames)]
    order = np.argsort(ts)
    ts_s = ts[order]
    T_s = [T_world_lidar[k] for k in order]
    tq = np.clip(ti, ts_s[0], ts_s[-1])
    if np.any(np.abs(tq - ti) > 0.05):
        log.warning("some image stamps lie > 50 ms outside the scan times; clamped")
    for T, f in zip(interpolate_poses(ts_s, T_s, tq), frames):
        out.append(T @ f.lidar.T_cam_lidar.inverse())
    return out


def trajectory_errors(T_est: Sequence[Pose], T_true: Sequence[Pose]) -> dict:
    """Absolute trajectory error (camera centres, rotation angles) of two pose lists in the same
    frame -> {'ate_rmse_m', 'ate_median_m', 'ate_max_m', 'rot_median_deg', 'rot_max_deg'}."""
    from cloudvision_vps.geometry import pose_errors

    e = np.array([pose_errors(a, b) for a, b in zip(T_est, T_true)])
    return {
        "ate_rmse_m": float(np.sqrt(np.mean(e[:, 0] ** 2))), "ate_median_m": float(np.median(e[:, 0])),
        "ate_max_m": float(e[:, 0].max()), "rot_median_deg": float(np.median(e[:, 1])),
        "rot_max_deg": float(e[:, 1].max()),
    }


#: a depth image read further than this (s) from its colour image keeps the colour image's pose:
#: beyond any pairing window a reader uses (TUM: 20 ms) plus a clock offset
MAX_DEPTH_OFFSET_S = 0.1


def depth_poses(recording: Recording, T_world_cam: Sequence[Pose], offset_s: float | None = None
                ) -> list[Pose | None]:
    """-> T_world_depth per frame: where each depth image is placed (None: a frame without
    depth). ``offset_s`` None (the map build's default): at its colour image's pose, through
    ``T_cam_depth``. A number: on the camera trajectory (the frames' ``T_world_cam`` at their
    colour time stamps, SE(3) interpolation) at the depth's own time stamp plus ``offset_s``
    (the depth sensor's clock against the pose source's; a frame without a depth time stamp:
    its colour one), then through ``T_cam_depth``; a frame read outside the trajectory's time
    span or more than ``MAX_DEPTH_OFFSET_S`` from its colour image keeps its colour image's
    pose, as does every frame of a recording whose frames do not all have time stamps.

    Why not by default: a TUM depth image is paired with the colour image nearest in time
    (within 20 ms, median 8.6 ms away on tum-fr1-rpy's map frames) and the camera turns
    ~0.8 deg in 10 ms there, yet placing the depth at its own stamp made that map less
    consistent (database frames against their neighbours' depth, median 1.02 -> 1.24 deg)
    and both rows of the real benchmark worse; the depth agreed best with the trajectory
    read 30-40 ms before its stamp, and even that did not make the benchmark better
    (docs/MAPPING.md, "Depth time stamps")."""
    frames = recording.frames
    colour = [None if f.depth is None else T_world_cam[i] @ f.depth.T_cam_depth
              for i, f in enumerate(frames)]
    if offset_s is None:
        return colour
    ti = np.array([np.nan if f.timestamp is None else float(f.timestamp) for f in frames])
    if len(frames) < 2 or np.any(np.isnan(ti)) or not np.all(np.diff(np.sort(ti)) > 0):
        log.warning("depth_time_offset: the frames' time stamps are missing or repeat; every "
                    "depth image stays at its colour image's pose")
        return colour
    td = np.array([ti[i] if f.depth is None or f.depth.timestamp is None
                   else float(f.depth.timestamp) for i, f in enumerate(frames)]) + offset_s
    order = np.argsort(ti)
    t_sorted, T_sorted = ti[order], [T_world_cam[k] for k in order]
    out, moved = list(colour), []
    for i, f in enumerate(frames):
        dt = td[i] - ti[i]
        inside = t_sorted[0] <= td[i] <= t_sorted[-1]
        if f.depth is not None and 0 < abs(dt) <= MAX_DEPTH_OFFSET_S and inside:
            T = interpolate_poses(t_sorted, T_sorted, np.array([td[i]]))[0]
            out[i] = T @ f.depth.T_cam_depth
            moved.append(dt)
    log.info("depth placed at its own time stamp %+.1f ms on %d of %d frames (median %+.1f ms "
             "from the colour image)", 1e3 * offset_s, len(moved), len(frames),
             1e3 * float(np.median(moved)) if moved else 0.0)
    return out
