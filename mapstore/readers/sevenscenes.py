"""7-Scenes folders: ``frame-NNNNNN.color.png|jpg``, ``frame-NNNNNN.depth.png`` (uint16 mm,
0 and 65535 invalid), ``frame-NNNNNN.pose.txt`` (4x4 camera-to-world).

The depth and colour cameras are different sensors and 7-Scenes does not register them: depth
is back-projected with the DEPTH intrinsics (585 / 585 / 320 / 240, or
``camera-intrinsics.txt`` when the folder has one), the colour images get their own camera
(nominal 525 / 525 / 320 / 240). The pose is used for both (``T_cam_depth`` = identity), the
usual approximation; a calibration refinement can correct the remaining offset.
Sequence folders (``seq-01/``, ...) inside a scene folder are read in order.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera

from .common import image_size, parse_intrinsics, pose_from_matrix, read_depth_png
from .recording import DepthFrame, Frame, Recording, RecordingError, file_bytes_loader

log = logging.getLogger(__name__)

DEPTH_INTRINSICS = (585.0, 585.0, 320.0, 240.0)
COLOR_INTRINSICS = (525.0, 525.0, 320.0, 240.0)
DEPTH_SCALE = 1000.0  # millimetres


def read_pose(path: Path):
    """A 7-Scenes ``frame-*.pose.txt`` (4 x 4, camera to world) -> ``T_world_cam`` Pose, its
    rotation re-orthonormalised (7-Scenes' drift off SO(3)); RecordingError when unreadable."""
    if not path.is_file():
        raise RecordingError(path, "pose file not found")
    try:
        M = np.loadtxt(path)
    except ValueError as exc:
        raise RecordingError(path, f"pose is not numbers: {exc}") from None
    if M.shape != (4, 4):
        raise RecordingError(path, f"pose must be a 4x4 matrix, got shape {M.shape}")
    return pose_from_matrix(M, str(path))


def read_7scenes(
    root: str | Path, color_camera: Camera | None = None,
    depth_intrinsics: tuple[float, float, float, float] | None = None,
) -> Recording:
    """Read a 7-Scenes sequence folder (or a scene folder of ``seq-*`` folders)."""
    root = Path(root)
    if not root.is_dir():
        raise RecordingError(root, "recording folder not found")
    folders = [root] if any(root.glob("frame-*.pose.txt")) else sorted(root.glob("seq-*"))
    stems = [(f, p.name[: -len(".pose.txt")]) for f in folders for p in sorted(f.glob("frame-*.pose.txt"))]
    if not stems:
        raise RecordingError(root, "no frame-*.pose.txt files (not a 7-Scenes folder)")
    if depth_intrinsics is None:
        k_file = root / "camera-intrinsics.txt"
        depth_intrinsics = (
            parse_intrinsics(k_file.read_text(), str(k_file)) if k_file.is_file() else DEPTH_INTRINSICS
        )
    frames = []
    depth_cam = color_cam = None
    for folder, stem in stems:
        color = next((folder / f"{stem}.color.{e}" for e in ("png", "jpg")
                      if (folder / f"{stem}.color.{e}").is_file()), None)
        if color is None:
            raise RecordingError(folder / f"{stem}.color.png", "colour image not found (.png or .jpg)")
        depth = folder / f"{stem}.depth.png"
        if not depth.is_file():
            raise RecordingError(depth, "depth image not found")
        if color_cam is None:
            w, h = image_size(color)
            color_cam = color_camera or Camera.pinhole(w, h, *COLOR_INTRINSICS)
            dw, dh = image_size(depth)
            depth_cam = Camera.pinhole(dw, dh, *depth_intrinsics)
        name = f"{stem}.color{color.suffix}" if folder == root else f"{folder.name}/{stem}.color{color.suffix}"
        frames.append(Frame(
            name=name, camera=color_cam, load_image=file_bytes_loader(color),
            T_world_cam=read_pose(folder / f"{stem}.pose.txt"), image_path=color,
            depth=DepthFrame(load=lambda d=depth: read_depth_png(d, DEPTH_SCALE),
                             camera=depth_cam, source=str(depth)),
        ))
    log.info("7-Scenes %s: %d frames, colour %s, depth %s", root, len(frames), color_cam, depth_cam)
    return Recording(frames, str(root), "7scenes", {
        "color_camera": color_cam.to_dict(), "depth_camera": depth_cam.to_dict(),
    })
