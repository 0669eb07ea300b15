"""Reading a query camera from the files robot teams already have.

- ``camera.json``: this project's form ``{"model", "width", "height", "params"}`` (the world's
  ``robot/camera.json``, ``Camera.to_dict()``), or a CameraInfo as JSON.
- ROS ``CameraInfo`` YAML: the calibration file of ``camera_calibration_parsers``
  (``image_width``, ``camera_matrix``, ``distortion_coefficients``, ``projection_matrix``,
  what ``camera_calibration`` writes and ``camera_info_url`` reads), or a ``ros2 topic echo
  --once /camera_info`` / ``rostopic echo -n 1`` dump (``k``/``K``, ``d``/``D``, ``p``/``P``).
  ``rectified=True`` for an ``image_rect`` topic (P, no distortion).
- COLMAP ``cameras.txt`` (``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...``): COLMAP puts the
  top-left pixel's centre at (0.5, 0.5), this project (and OpenCV, ROS) at (0, 0): the
  principal point is shifted by -0.5 px on reading.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

from cloudvision_vps.geometry import Camera

__all__ = ["read_camera_file"]


def _matrix(value: Any) -> Any:
    """camera_calibration_parsers stores matrices as {rows, cols, data}."""
    return value.get("data") if isinstance(value, Mapping) else value


def camera_from_mapping(d: Mapping[str, Any], rectified: bool = False) -> Camera:
    """A parsed JSON/YAML document -> Camera (the project's form or a CameraInfo)."""
    if {"model", "width", "height", "params"} <= set(d):
        if rectified:
            raise ValueError("rectified applies to ROS CameraInfo files only")
        return Camera.from_dict(d)
    if "camera_matrix" in d:  # camera_calibration_parsers' YAML
        d = {"width": d.get("image_width"), "height": d.get("image_height"),
             "distortion_model": d.get("distortion_model", ""),
             "K": _matrix(d.get("camera_matrix")), "D": _matrix(d.get("distortion_coefficients")) or [],
             "P": _matrix(d.get("projection_matrix")) or ()}
    if not any(k in d for k in ("K", "k")):
        raise ValueError("neither a camera {model, width, height, params} nor a ROS CameraInfo "
                         "(no K / camera_matrix)")
    return Camera.from_ros_camera_info(d, rectified=rectified)


def _colmap(text: str, camera_id: int | None) -> Camera:
    cams: dict[int, Camera] = {}
    for i, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 5:
            raise ValueError(f"line {i}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'")
        try:
            cid, w, h = int(parts[0]), int(parts[2]), int(parts[3])
            params = [float(x) for x in parts[4:]]
        except ValueError as exc:
            raise ValueError(f"line {i}: {exc}") from None
        cams[cid] = Camera.from_colmap(parts[1].upper(), w, h, params, pixel_center=0.5)
    if not cams:
        raise ValueError("no camera in the file")
    if camera_id is not None:
        if camera_id not in cams:
            raise ValueError(f"no camera {camera_id}; the file has {sorted(cams)}")
        return cams[camera_id]
    if len(cams) > 1:
        raise ValueError(f"{len(cams)} cameras ({sorted(cams)}): choose one (camera id)")
    return next(iter(cams.values()))


def read_camera_file(path: str | os.PathLike, rectified: bool = False,
                     camera_id: int | None = None) -> Camera:
    """The camera in a ``camera.json``, a ROS CameraInfo YAML or a COLMAP ``cameras.txt``
    (told apart by content). ValueError naming the file when it is none of these.
    ``camera_id``: which camera of a COLMAP file with several."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the camera file ({exc})") from None
    try:
        stripped = text.lstrip()
        if stripped.startswith("{"):
            return camera_from_mapping(json.loads(text), rectified)
        first = next((ln for ln in stripped.splitlines() if ln.strip() and not ln.startswith("#")), "")
        if first.split() and first.split()[0].isdigit() and ":" not in first:
            if rectified:
                raise ValueError("rectified applies to ROS CameraInfo files only")
            return _colmap(text, camera_id)
        try:
            import yaml
        except ImportError:
            raise ValueError("reading a ROS CameraInfo YAML needs PyYAML (pip install pyyaml)") from None
        try:
            doc = next(iter(yaml.safe_load_all(text)), None)  # a topic echo may end in '---'
        except yaml.YAMLError as exc:
            raise ValueError(f"not YAML ({exc})") from None
        if not isinstance(doc, Mapping):
            raise ValueError("not a camera.json, CameraInfo YAML or COLMAP cameras.txt")
        return camera_from_mapping(doc, rectified)
    except (ValueError, TypeError, KeyError) as exc:  # JSONDecodeError is a ValueError
        raise ValueError(f"{path}: {exc}") from None
