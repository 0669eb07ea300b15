"""Pose list files: one ``name tx ty tz qx qy qz qw`` line per image (camera-to-map).

The same layout as the synthetic world's ``robot/poses.txt`` ground truth, so estimates and
truth compare line by line. Blank lines and lines starting with ``#`` are ignored on reading.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from cloudvision_vps.geometry import Pose

__all__ = ["format_pose_line", "read_poses", "write_poses"]


def format_pose_line(name: str, T_map_cam: Pose) -> str:
    """``name tx ty tz qx qy qz qw`` (metres, unit quaternion with w >= 0), no newline."""
    if not name or any(ch.isspace() for ch in name):
        raise ValueError(f"pose name must be non-empty without white space, got {name!r}")
    q = T_map_cam.quat_xyzw()
    t = T_map_cam.t
    return f"{name} {t[0]:.6f} {t[1]:.6f} {t[2]:.6f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"


def write_poses(path: str | os.PathLike, rows: Iterable[tuple[str, Pose]]) -> Path:
    """Write (name, T_map_cam) rows; -> the path."""
    path = Path(path)
    text = "".join(format_pose_line(n, T) + "\n" for n, T in rows)
    path.write_text(text)
    return path


def read_poses(path: str | os.PathLike) -> dict[str, Pose]:
    """-> {name: T_map_cam} in file order; ValueError naming the file and line on bad input."""
    path = Path(path)
    out: dict[str, Pose] = {}
    for i, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 8:
            raise ValueError(f"{path}:{i}: expected 'name tx ty tz qx qy qz qw', got {len(parts)} fields")
        try:
            v = [float(x) for x in parts[1:]]
            T = Pose.from_quat_xyzw(v[3:], v[:3])
        except ValueError as exc:
            raise ValueError(f"{path}:{i}: {exc}") from None
        if parts[0] in out:
            raise ValueError(f"{path}:{i}: duplicate name {parts[0]!r}")
        out[parts[0]] = T
    return out
