"""The common output of every reader: a ``Recording`` of ``Frame`` objects.

A frame is one colour image (the candidate database image) plus, optionally, the range data
recorded with it: a LiDAR scan in the sensor frame (``LidarScan``, with ``T_cam_lidar``) or a
depth image with its own camera (``DepthFrame``, with ``T_cam_depth``). Heavy data (pixels,
points) is loaded lazily through ``load()`` so that a long recording fits in memory.

Poses: ``Frame.T_world_cam`` is the colour camera's pose at the image timestamp in the
recording's world frame, or None when the source has no poses (then a pose estimator such as
kiss-icp fills them in). ``LidarScan.T_world_lidar`` is the sensor pose at the scan time when
the source gives it (it may differ from ``T_world_cam @ T_cam_lidar`` when the sensors are not
simultaneous).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from cloudvision_vps.geometry import Camera, Pose


class RecordingError(ValueError):
    """Bad input: names the file (or topic/field) and the problem."""

    def __init__(self, file: str | Path, problem: str):
        self.file = str(file)
        self.problem = problem
        super().__init__(f"{self.file}: {problem}")


@dataclass
class LidarScan:
    """A LiDAR scan. ``load()`` -> (points (N, 3) float32 in the LiDAR frame,
    intensity (N,) float32 or None).

    Several cameras' frames taken with one scan carry one LidarScan each (each with its
    camera's ``T_cam_lidar``) but the same ``load`` object: consumers use the scan once
    (``same_scan``)."""

    load: Callable[[], tuple[np.ndarray, np.ndarray | None]]
    T_cam_lidar: Pose
    timestamp: float | None = None
    T_world_lidar: Pose | None = None
    source: str = ""
    #: When the scan has per-point time: ``() -> (points as recorded (not deskewed),
    #: intensity or None, absolute per-point times (N,) float64 in s)``.
    load_timed: Callable[[], tuple[np.ndarray, np.ndarray | None, np.ndarray]] | None = None

    def same_scan(self, other: "LidarScan | None") -> bool:
        """True when ``other`` is this scan seen from another camera's frame."""
        return other is not None and other.load is self.load


@dataclass
class DepthFrame:
    """A depth image. ``load()`` -> (H, W) float32 depth in metres along the optical axis,
    0 where invalid. ``camera`` is the DEPTH camera; ``T_cam_depth`` maps depth-camera points
    into the colour camera frame."""

    load: Callable[[], np.ndarray]
    camera: Camera
    T_cam_depth: Pose = field(default_factory=Pose.identity)
    timestamp: float | None = None
    source: str = ""


@dataclass
class Frame:
    """One colour image with its pose and (optionally) range data."""

    name: str
    camera: Camera
    load_image: Callable[[], bytes]
    T_world_cam: Pose | None = None
    timestamp: float | None = None
    image_path: Path | None = None
    lidar: LidarScan | None = None
    depth: DepthFrame | None = None

    def T_world_lidar(self) -> Pose | None:
        """The scan's pose: its own, else the camera's pose through ``T_cam_lidar`` (None
        without a scan or a pose)."""
        if self.lidar is None:
            return None
        if self.lidar.T_world_lidar is not None:
            return self.lidar.T_world_lidar
        return None if self.T_world_cam is None else self.T_world_cam @ self.lidar.T_cam_lidar


@dataclass
class Recording:
    """Frames in time order, with where they came from."""

    frames: list[Frame]
    source: str
    format: str
    metadata: dict = field(default_factory=dict)
    #: A cloud already in the world frame (generic folders): ``() -> (points (N, 3) float32,
    #: intensity (N,) float32 or None)``; used instead of per-frame range data.
    world_cloud: Callable[[], tuple[np.ndarray, np.ndarray | None]] | None = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def has_poses(self) -> bool:
        return all(f.T_world_cam is not None for f in self.frames)

    @property
    def kind(self) -> str:
        """'lidar', 'depth', 'cloud' (one world cloud) or 'images' (no range data)."""
        if self.world_cloud is not None:
            return "cloud"
        if self.frames and all(f.lidar is not None for f in self.frames):
            return "lidar"
        if self.frames and all(f.depth is not None for f in self.frames):
            return "depth"
        return "images"

    def subset(self, indices) -> "Recording":
        return replace(self, frames=[self.frames[i] for i in indices])


def file_bytes_loader(path: Path) -> Callable[[], bytes]:
    """A loader reading a file's bytes, raising RecordingError when it is unreadable."""

    def load() -> bytes:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise RecordingError(path, f"cannot read image: {exc.strerror or exc}") from None
        if not data:
            raise RecordingError(path, "image file is empty")
        return data

    return load
