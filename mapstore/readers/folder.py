"""A generic folder: a point cloud already in the world frame, images, TUM poses, intrinsics.

Layout::

    cloud.ply | cloud.pcd        the map cloud, world frame, metres (open3d reads it)
    images/                      colour images (.png / .jpg), sorted by name
    images.txt                   optional ``timestamp filename`` lines; otherwise each image's
                                 name (without extension) must be its timestamp in seconds
    poses.txt                    TUM trajectory of the CAMERA (camera-to-world), interpolated
                                 on SE(3) at the image timestamps
    camera.json | intrinsics.txt camera {"model", "width", "height", "params"} (COLMAP order),
                                 or ``fx fy cx cy`` / a 3x3 K (pinhole, size from the images)
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, interpolate_poses

from .common import image_size, parse_intrinsics, read_point_cloud_file, read_tum_trajectory
from .recording import Frame, Recording, RecordingError, file_bytes_loader
from .tum import read_file_list

log = logging.getLogger(__name__)


def _read_camera(root: Path, first_image: Path) -> Camera:
    if (root / "camera.json").is_file():
        path = root / "camera.json"
        try:
            return Camera.from_dict(json.loads(path.read_text()))
        except (ValueError, TypeError) as exc:
            raise RecordingError(path, f"invalid camera: {exc}") from None
    path = root / "intrinsics.txt"
    if not path.is_file():
        raise RecordingError(path, "no camera.json or intrinsics.txt")
    w, h = image_size(first_image)
    return Camera.pinhole(w, h, *parse_intrinsics(path.read_text(), str(path)))


def read_folder(root: str | Path, camera: Camera | None = None,
                poses: str | Path | None = None) -> Recording:
    root = Path(root)
    if not root.is_dir():
        raise RecordingError(root, "recording folder not found")
    cloud = next((root / n for n in ("cloud.ply", "cloud.pcd") if (root / n).is_file()), None)
    if cloud is None:
        raise RecordingError(root / "cloud.ply", "no cloud.ply or cloud.pcd")
    if (root / "images.txt").is_file():
        t, names = read_file_list(root / "images.txt")
        images = [root / "images" / Path(n).name if not (root / n).is_file() else root / n for n in names]
    else:
        images = sorted(p for p in (root / "images").glob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        if not images:
            raise RecordingError(root / "images", "no .png/.jpg images")
        try:
            t = np.array([float(p.stem) for p in images])
        except ValueError:
            raise RecordingError(root / "images", "image names are not timestamps and there is "
                                 "no images.txt") from None
        order = np.argsort(t)
        t, images = t[order], [images[k] for k in order]
    for im in images:
        if not im.is_file():
            raise RecordingError(im, "image not found")
    cam = camera or _read_camera(root, images[0])
    pose_path = Path(poses) if poses else root / "poses.txt"
    tp, traj = read_tum_trajectory(pose_path)
    try:
        T = interpolate_poses(tp, traj, t)
    except ValueError as exc:
        raise RecordingError(pose_path, f"cannot interpolate at the image times: {exc}") from None
    frames = [
        Frame(name=im.name, camera=cam, load_image=file_bytes_loader(im), T_world_cam=T[i],
              timestamp=float(t[i]), image_path=im)
        for i, im in enumerate(images)
    ]
    log.info("folder %s: %d images, cloud %s", root, len(frames), cloud.name)
    return Recording(frames, str(root), "folder", {"cloud": str(cloud)},
                     world_cloud=lambda: read_point_cloud_file(cloud))
