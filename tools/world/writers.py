"""Writers for the recording formats real data comes in (KITTI odometry, 7-Scenes, robot run).

All poses are in the world frame = map frame (metres, z up). KITTI ``poses.txt`` holds
camera-to-world 3x4 matrices in that frame: frame 0 is NOT the identity.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose


def _fmt(values) -> str:
    return " ".join(f"{float(x):.9e}" for x in values)


def _png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"{path}: could not write the image")


class KittiWriter:
    """``folder/`` with ``image_2/NNNNNN.png``, ``velodyne/NNNNNN.bin`` (float32 x, y, z,
    reflectance in the LiDAR frame), ``calib.txt``, ``poses.txt`` (camera-to-world, row-major
    3x4 per line), ``times.txt`` (seconds), and with moving objects ``labels/NNNNNN.label``."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        (self.folder / "image_2").mkdir(parents=True, exist_ok=True)
        (self.folder / "velodyne").mkdir(parents=True, exist_ok=True)
        self.poses: list[Pose] = []
        self.times: list[float] = []

    def add(self, rgb: np.ndarray, scan: np.ndarray, T_world_cam: Pose, time_s: float,
            labels: np.ndarray | None = None) -> None:
        """``labels`` (N,) uint32 per scan point -> ``labels/NNNNNN.label`` (SemanticKITTI:
        semantic id in the low 16 bits, instance in the high 16; map building never reads it)."""
        i = len(self.poses)
        if labels is not None:
            labels = np.ascontiguousarray(labels, dtype="<u4")
            if labels.shape != (len(scan),):
                raise ValueError(f"labels must be ({len(scan)},), got {labels.shape}")
            (self.folder / "labels").mkdir(exist_ok=True)
            (self.folder / "labels" / f"{i:06d}.label").write_bytes(labels.tobytes())
        _png(self.folder / "image_2" / f"{i:06d}.png", rgb)
        scan = np.ascontiguousarray(scan, dtype="<f4")
        if scan.ndim != 2 or scan.shape[1] != 4:
            raise ValueError(f"scan must be (N, 4), got {scan.shape}")
        (self.folder / "velodyne" / f"{i:06d}.bin").write_bytes(scan.tobytes())
        self.poses.append(T_world_cam)
        self.times.append(float(time_s))

    def finish(self, camera: Camera, T_cam_lidar: Pose) -> None:
        P = np.hstack([camera.K, np.zeros((3, 1))])
        lines = [f"P{k}: {_fmt(P.ravel())}" for k in range(4)]
        lines.append(f"Tr: {_fmt(T_cam_lidar.matrix()[:3].ravel())}")
        (self.folder / "calib.txt").write_text("\n".join(lines) + "\n")
        (self.folder / "poses.txt").write_text(
            "".join(_fmt(T.matrix()[:3].ravel()) + "\n" for T in self.poses))
        (self.folder / "times.txt").write_text("".join(f"{t:.6e}\n" for t in self.times))


class SevenScenesWriter:
    """``folder/frame-NNNNNN.{color.png, depth.png, pose.txt}`` + ``camera-intrinsics.txt``
    (3x3 K). Depth uint16 millimetres, 0 = invalid; pose 4x4 camera-to-world."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.n = 0

    def add(self, rgb: np.ndarray, depth_m: np.ndarray, T_world_cam: Pose) -> None:
        import cv2

        stem = self.folder / f"frame-{self.n:06d}"
        _png(Path(f"{stem}.color.png"), rgb)
        mm = np.where((depth_m > 0) & (depth_m < 65.0), np.round(depth_m * 1000.0), 0).astype(np.uint16)
        if not cv2.imwrite(f"{stem}.depth.png", mm):
            raise OSError(f"{stem}.depth.png: could not write")
        Path(f"{stem}.pose.txt").write_text(
            "".join("\t".join(f"{x:.9e}" for x in row) + "\n" for row in T_world_cam.matrix()))
        self.n += 1

    def finish(self, camera: Camera) -> None:
        (self.folder / "camera-intrinsics.txt").write_text(
            "".join(" ".join(f"{x:.9e}" for x in row) + "\n" for row in camera.K))


class RobotWriter:
    """``folder/images/NNNNNN.png``, ``camera.json`` (Camera.to_dict()), ``poses.txt``
    (``name tx ty tz qx qy qz qw``, T_map_cam), ``times.txt`` (``name seconds``)."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        (self.folder / "images").mkdir(parents=True, exist_ok=True)
        self.rows: list[str] = []
        self.times: list[str] = []

    def add(self, rgb: np.ndarray, T_map_cam: Pose, time_s: float) -> None:
        name = f"{len(self.rows):06d}.png"
        _png(self.folder / "images" / name, rgb)
        q = T_map_cam.quat_xyzw()
        self.rows.append(f"{name} {_fmt(T_map_cam.t)} {_fmt(q)}\n")
        self.times.append(f"{name} {time_s:.6f}\n")

    def finish(self, camera: Camera) -> None:
        (self.folder / "camera.json").write_text(json.dumps(camera.to_dict(), indent=1) + "\n")
        (self.folder / "poses.txt").write_text("".join(self.rows))
        (self.folder / "times.txt").write_text("".join(self.times))
