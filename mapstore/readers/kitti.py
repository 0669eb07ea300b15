"""KITTI odometry layout: ``velodyne/NNNNNN.bin``, ``image_2/NNNNNN.png``, ``calib.txt``,
``poses.txt`` (camera-to-world 3x4 of camera 0), ``times.txt``.

``calib.txt`` holds ``P0..P3`` (3x4, ``K [I | t]`` of each rectified camera relative to
camera 0) and ``Tr`` (or ``Tr_velo_to_cam``): LiDAR -> camera 0. The image folder ``image_K``
uses ``PK``, so ``T_camK_cam0 = [I | K^-1 PK[:, 3]]``. Optional extras (the shared DGP data):
``times_lidar.txt`` (scan timestamps) and ``poses_lidar_time.txt`` (camera-0 pose at the scan
time), used to place each scan at its own time.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .common import image_size, pose_from_matrix, read_kitti_bin, read_pose_file, read_times
from .recording import Frame, LidarScan, Recording, RecordingError, file_bytes_loader

log = logging.getLogger(__name__)


def read_kitti_calib(path: Path, image_dir: str) -> tuple[np.ndarray, Pose, Pose]:
    """-> (K (3, 3), T_cam_cam0, T_cam0_lidar) for camera ``image_dir`` ('image_2' -> P2)."""
    if not path.is_file():
        raise RecordingError(path, "calibration file not found")
    entries: dict[str, np.ndarray] = {}
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if ":" not in line:
            continue
        key, val = line.split(":", 1)
        try:
            entries[key.strip()] = np.array(val.split(), dtype=np.float64)
        except ValueError:
            raise RecordingError(f"{path}:{i}", f"{key.strip()} is not numbers") from None
    pkey = "P" + image_dir.rsplit("_", 1)[-1]
    if pkey not in entries:
        raise RecordingError(path, f"no {pkey} (projection of {image_dir}); has {sorted(entries)}")
    P = entries[pkey]
    if P.size != 12:
        raise RecordingError(path, f"{pkey} needs 12 numbers, got {P.size}")
    P = P.reshape(3, 4)
    K = P[:, :3]
    if abs(K[2, 2] - 1) > 1e-9 or abs(K[1, 0]) + abs(K[2, 0]) + abs(K[2, 1]) > 1e-9 or K[0, 0] <= 0:
        raise RecordingError(path, f"{pkey} is not K [I | t] with an upper-triangular K")
    T_cam_cam0 = Pose(np.eye(3), np.linalg.solve(K, P[:, 3]))
    tr = entries.get("Tr", entries.get("Tr_velo_to_cam"))
    if tr is None:
        raise RecordingError(path, "no Tr (LiDAR -> camera 0 extrinsic)")
    if tr.size != 12:
        raise RecordingError(path, f"Tr needs 12 numbers, got {tr.size}")
    return K, T_cam_cam0, pose_from_matrix(tr.reshape(3, 4), f"{path} (Tr)")


def read_kitti(
    root: str | Path, image_dir: str = "image_2", poses: str | Path | None = None,
    camera: Camera | None = None, require_poses: bool = False,
) -> Recording:
    """Read a KITTI odometry sequence folder. ``poses`` overrides ``poses.txt`` (KITTI or TUM
    form, camera 0); ``camera`` overrides the intrinsics from calib.txt."""
    root = Path(root)
    if not root.is_dir():
        raise RecordingError(root, "recording folder not found")
    scans = sorted((root / "velodyne").glob("*.bin"))
    images = sorted((root / image_dir).glob("*.png")) + sorted((root / image_dir).glob("*.jpg"))
    images.sort(key=lambda p: p.stem)
    if not scans:
        raise RecordingError(root / "velodyne", "no .bin scans")
    if len(images) != len(scans):
        raise RecordingError(root / image_dir, f"has {len(images)} images for {len(scans)} scans")
    for s, im in zip(scans, images):
        if s.stem != im.stem:
            raise RecordingError(im, f"image and scan names do not pair up ({im.name} vs {s.name})")
    n = len(scans)
    K, T_cam_cam0, T_cam0_lidar = read_kitti_calib(root / "calib.txt", image_dir)
    w, h = image_size(images[0])
    cam = camera or Camera.from_K(K, w, h)
    times = read_times(root / "times.txt", n) if (root / "times.txt").is_file() else None
    pose_path = Path(poses) if poses else root / "poses.txt"
    T_world_cam0 = read_pose_file(pose_path, times, n) if (poses or pose_path.is_file()) else None
    if T_world_cam0 is None and require_poses:
        raise RecordingError(pose_path, "file not found (poses are required)")
    lidar_times = lidar_poses = None
    if (root / "times_lidar.txt").is_file():
        lidar_times = read_times(root / "times_lidar.txt", n)
    if not poses and (root / "poses_lidar_time.txt").is_file():
        lidar_poses = read_pose_file(root / "poses_lidar_time.txt", None, n)
    T_cam0_cam = T_cam_cam0.inverse()
    T_cam_lidar = T_cam_cam0 @ T_cam0_lidar
    frames = []
    for i, (s, im) in enumerate(zip(scans, images)):
        T_wc = T_world_cam0[i] @ T_cam0_cam if T_world_cam0 is not None else None
        T_wl = None
        if lidar_poses is not None:
            T_wl = lidar_poses[i] @ T_cam0_lidar
        elif T_world_cam0 is not None:
            T_wl = T_world_cam0[i] @ T_cam0_lidar
        scan = LidarScan(
            load=lambda s=s: read_kitti_bin(s), T_cam_lidar=T_cam_lidar,
            timestamp=float(lidar_times[i]) if lidar_times is not None else (
                float(times[i]) if times is not None else None),
            T_world_lidar=T_wl, source=str(s),
        )
        frames.append(Frame(
            name=im.name, camera=cam, load_image=file_bytes_loader(im), T_world_cam=T_wc,
            timestamp=float(times[i]) if times is not None else None, image_path=im, lidar=scan,
        ))
    log.info("KITTI %s: %d frames, camera %s", root, n, cam)
    return Recording(frames, str(root), "kitti", {"image_dir": image_dir, "poses": str(pose_path)})
