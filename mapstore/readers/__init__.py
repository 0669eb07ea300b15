"""Scout recordings -> ``Recording`` (frames with images, poses and LiDAR scans or depth).

``read_recording(source, format, **options)`` dispatches to one reader; ``READERS`` lists them.
Readers are imported lazily so importing this package is cheap.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from .recording import DepthFrame, Frame, LidarScan, Recording, RecordingError

#: format name -> (module, function)
READERS: dict[str, tuple[str, str]] = {
    "kitti": ("kitti", "read_kitti"),
    "7scenes": ("sevenscenes", "read_7scenes"),
    "tum-rgbd": ("tum", "read_tum_rgbd"),
    "rosbag": ("rosbag", "read_rosbag"),
    "folder": ("folder", "read_folder"),
}


def read_recording(source: str | Path, format: str, **options) -> Recording:
    """Read ``source`` with the reader for ``format`` (see ``READERS``); options go to it."""
    if format not in READERS:
        raise ValueError(f"unknown recording format {format!r}; valid: {sorted(READERS)}")
    module, func = READERS[format]
    return getattr(importlib.import_module(f"{__name__}.{module}"), func)(source, **options)


__all__ = ["DepthFrame", "Frame", "LidarScan", "Recording", "RecordingError", "READERS",
           "read_recording"]
