"""TUM RGB-D: ``rgb.txt`` and ``depth.txt`` (``timestamp filename`` lines), ``groundtruth.txt``
(TUM trajectory), depth PNG uint16 with 5000 units per metre.

Each colour image is paired with the depth image nearest in time (within ``max_dt`` seconds),
and gets the ground-truth pose interpolated on SE(3) at its timestamp (images outside the
trajectory are dropped, with a log line). The default cameras are the TUM defaults
(525 / 525 / 319.5 / 239.5, registered depth, so one camera for both) unless overridden.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, interpolate_poses

from .common import image_size, nearest_index, read_depth_png, read_tum_trajectory
from .recording import DepthFrame, Frame, Recording, RecordingError, file_bytes_loader

log = logging.getLogger(__name__)

TUM_INTRINSICS = (525.0, 525.0, 319.5, 239.5)
DEPTH_SCALE = 5000.0


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """``timestamp filename`` lines ('#' comments) -> (times (N,) float64, names), sorted."""
    if not path.is_file():
        raise RecordingError(path, "file not found")
    times, names = [], []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) < 2:
            raise RecordingError(f"{path}:{i}", "needs 'timestamp filename'")
        try:
            times.append(float(parts[0]))
        except ValueError:
            raise RecordingError(f"{path}:{i}", f"timestamp {parts[0]!r} is not a number") from None
        names.append(parts[1])
    if not names:
        raise RecordingError(path, "no entries")
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], [names[k] for k in order]


def read_tum_rgbd(
    root: str | Path, camera: Camera | None = None,
    depth_intrinsics: tuple[float, float, float, float] | None = None,
    poses: str | Path | None = None, max_dt: float = 0.02,
) -> Recording:
    """Read a TUM RGB-D sequence folder; ``poses`` overrides ``groundtruth.txt`` (TUM form)."""
    root = Path(root)
    if not root.is_dir():
        raise RecordingError(root, "recording folder not found")
    t_rgb, rgb = read_file_list(root / "rgb.txt")
    t_depth, depth = read_file_list(root / "depth.txt")
    t_gt, gt = read_tum_trajectory(Path(poses) if poses else root / "groundtruth.txt")
    j, dt = nearest_index(t_depth, t_rgb)
    keep = (dt <= max_dt) & (t_rgb >= t_gt[0]) & (t_rgb <= t_gt[-1])
    if not np.any(keep):
        raise RecordingError(root / "rgb.txt", f"no image has a depth image within {max_dt} s "
                             "and a ground-truth pose")
    if np.sum(~keep):
        log.info("TUM %s: dropped %d of %d images (no depth within %.3f s or outside the "
                 "trajectory)", root, int(np.sum(~keep)), len(rgb), max_dt)
    idx = np.flatnonzero(keep)
    T = interpolate_poses(t_gt, gt, t_rgb[idx])
    first = root / rgb[idx[0]]
    w, h = image_size(first)
    cam = camera or Camera.pinhole(w, h, *TUM_INTRINSICS)
    dw, dh = image_size(root / depth[j[idx[0]]])
    dcam = Camera.pinhole(dw, dh, *(depth_intrinsics or TUM_INTRINSICS))
    frames = []
    for k, i in enumerate(idx):
        im, dp = root / rgb[i], root / depth[j[i]]
        if not im.is_file():
            raise RecordingError(im, "image not found")
        frames.append(Frame(
            name=Path(rgb[i]).name, camera=cam, load_image=file_bytes_loader(im),
            T_world_cam=T[k], timestamp=float(t_rgb[i]), image_path=im,
            depth=DepthFrame(load=lambda d=dp: read_depth_png(d, DEPTH_SCALE, invalid=(0,)),
                             camera=dcam, timestamp=float(t_depth[j[i]]), source=str(dp)),
        ))
    return Recording(frames, str(root), "tum-rgbd", {"max_dt": max_dt})
