"""Pose list files in the formats robot and mapping people use (read and write).

| format | one line per image | pose stored | used by |
|---|---|---|---|
| ``cloudvision`` | ``name tx ty tz qx qy qz qw`` | T_map_cam (camera-to-map) | this project, the world's ``robot/poses.txt`` |
| ``tum`` | ``timestamp tx ty tz qx qy qz qw`` | T_map_cam (camera-to-map) | TUM RGB-D, evo (``evo_ape tum``) |
| ``hloc`` | ``name qw qx qy qz tx ty tz`` | T_cam_map (map-to-camera, COLMAP's cam_from_world) | hloc (``localize_sfm``), the Long-Term Visual Localization benchmark |
| ``kitti`` | ``r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz`` | T_map_cam as a 3x4 matrix | KITTI odometry, evo (``evo_ape kitti``) |

The camera frame is OpenCV's optical frame everywhere (x right, y down, z forward: ROS's
``*_optical_frame``); metres; quaternions are unit, written with w >= 0. ``tum`` lines carry
a time stamp instead of a name, ``kitti`` lines carry neither (the line order is the image
order). Blank lines and lines starting with ``#`` are ignored on reading.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np

from cloudvision_vps.geometry import Pose

__all__ = ["POSE_FORMATS", "format_pose_line", "parse_pose_line", "read_poses", "write_poses"]

POSE_FORMATS = ("cloudvision", "tum", "hloc", "kitti")
_FIELDS = {"cloudvision": 8, "tum": 8, "hloc": 8, "kitti": 12}
_LAYOUT = {
    "cloudvision": "name tx ty tz qx qy qz qw", "tum": "timestamp tx ty tz qx qy qz qw",
    "hloc": "name qw qx qy qz tx ty tz", "kitti": "12 numbers of the 3x4 matrix [R | t]",
}


def _check_format(fmt: str) -> None:
    if fmt not in POSE_FORMATS:
        raise ValueError(f"pose format must be one of {POSE_FORMATS}, got {fmt!r}")


def format_pose_line(name: str | float | None, T_map_cam: Pose, fmt: str = "cloudvision") -> str:
    """One line (no newline) of ``fmt`` for the camera-to-map pose ``T_map_cam``.

    ``name``: the image name (``cloudvision``, ``hloc``), its time stamp in seconds (``tum``),
    ignored (``kitti``).
    """
    _check_format(fmt)
    if fmt == "kitti":
        M = T_map_cam.matrix()[:3, :4]
        return " ".join(f"{x:.9e}" for x in M.reshape(-1))
    if fmt == "tum":
        if isinstance(name, bool) or not isinstance(name, (int, float, np.floating)):
            raise ValueError(f"a tum line needs a time stamp in seconds, got {name!r}")
        head = f"{float(name):.6f}"
    else:
        if not name or not isinstance(name, str) or any(ch.isspace() for ch in name):
            raise ValueError(f"pose name must be non-empty without white space, got {name!r}")
        head = name
    if fmt == "hloc":
        T = T_map_cam.inverse()
        x, y, z, w = T.quat_xyzw()
        t = T.t
        return f"{head} {w:.9f} {x:.9f} {y:.9f} {z:.9f} {t[0]:.6f} {t[1]:.6f} {t[2]:.6f}"
    q, t = T_map_cam.quat_xyzw(), T_map_cam.t
    return f"{head} {t[0]:.6f} {t[1]:.6f} {t[2]:.6f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"


def parse_pose_line(line: str, fmt: str = "cloudvision") -> tuple[str | float | None, Pose]:
    """-> (name, or time stamp for ``tum``, or None for ``kitti``; T_map_cam). ValueError on
    a malformed line."""
    _check_format(fmt)
    parts = line.split()
    if len(parts) != _FIELDS[fmt]:
        raise ValueError(f"expected '{_LAYOUT[fmt]}' ({_FIELDS[fmt]} fields), got {len(parts)}")
    head, nums = (None, parts) if fmt == "kitti" else (parts[0], parts[1:])
    v = np.array([float(x) for x in nums])
    if not np.all(np.isfinite(v)):
        raise ValueError("non-finite number")
    if fmt == "kitti":
        M = np.eye(4)
        M[:3, :4] = v.reshape(3, 4)
        return None, Pose.from_matrix(M)
    if fmt == "hloc":
        T_cam_map = Pose.from_quat_xyzw(np.r_[v[1:4], v[0]], v[4:7])
        return head, T_cam_map.inverse()
    T = Pose.from_quat_xyzw(v[3:7], v[:3])
    return (float(head) if fmt == "tum" else head), T


def write_poses(path: str | os.PathLike, rows: Iterable[tuple[str | float | None, Pose]],
                fmt: str = "cloudvision") -> Path:
    """Write (name or time stamp, T_map_cam) rows in ``fmt``; -> the path."""
    path = Path(path)
    path.write_text("".join(format_pose_line(n, T, fmt) + "\n" for n, T in rows))
    return path


def read_poses(path: str | os.PathLike, fmt: str = "cloudvision") -> dict:
    """-> {name: T_map_cam} in file order (keys: time stamps for ``tum``, line indices from 0
    for ``kitti``); ValueError naming the file and line on bad input."""
    _check_format(fmt)
    path = Path(path)
    out: dict = {}
    k = 0
    for i, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            name, T = parse_pose_line(line, fmt)
        except ValueError as exc:
            raise ValueError(f"{path}:{i}: {exc}") from None
        if name is None:
            name, k = k, k + 1
        if name in out:
            raise ValueError(f"{path}:{i}: duplicate {'time stamp' if fmt == 'tum' else 'name'} "
                             f"{name!r}")
        out[name] = T
    return out
