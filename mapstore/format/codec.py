"""Encoding of the map's files: ``.npy`` arrays (header checked before any data is read) and
the JSON documents (images.json entries, metadata.json, manifest.json)."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from . import layout as L
from .errors import MapFormatError

# ----------------------------------------------------------------------------- .npy


def read_npy(path: Path, file: str, dtype, shape: Sequence[int | None]) -> np.ndarray:
    """Read a little-endian C-order .npy file of exactly ``dtype`` and ``shape`` (None = any).

    The header is checked before the data is read, and the file size must equal the header
    plus the data (no truncation, no trailing bytes). Never unpickles.
    """
    want = np.dtype(dtype).newbyteorder("<")
    fmt = np.lib.format
    try:
        with open(path, "rb") as f:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shp, fortran, dt = fmt.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shp, fortran, dt = fmt.read_array_header_2_0(f)
            else:
                raise MapFormatError(file, f"unsupported .npy version {version}")
            offset = f.tell()
            if dt.hasobject:
                raise MapFormatError(file, "holds Python objects (pickles are refused)")
            if dt != want:
                raise MapFormatError(file, f"dtype is {dt.str}, expected {want.str} ({want})")
            if fortran:
                raise MapFormatError(file, "is Fortran-ordered, expected C order")
            want_s = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            if len(shp) != len(shape) or any(s is not None and s != d for s, d in zip(shape, shp)):
                raise MapFormatError(file, f"shape is {shp}, expected {want_s}")
            count = int(np.prod(shp, dtype=np.int64))
            expected = offset + count * want.itemsize
            actual = os.fstat(f.fileno()).st_size
            if actual < expected:
                raise MapFormatError(
                    file, f"truncated: {actual} bytes, the header {shp} needs {expected}"
                )
            if actual > expected:
                raise MapFormatError(file, f"{actual - expected} unexpected bytes after the data")
            a = np.fromfile(f, dtype=want, count=count)
    except FileNotFoundError:
        raise MapFormatError(file, "missing file") from None
    except MapFormatError:
        raise
    except (ValueError, OSError, EOFError) as exc:
        raise MapFormatError(file, f"not a valid .npy file: {exc}") from None
    if a.size != count:
        raise MapFormatError(file, f"truncated: read {a.size} of {count} values")
    return a.reshape(shp).astype(np.dtype(dtype), copy=False)


# ----------------------------------------------------------------------------- JSON


def dumps(doc: Any) -> bytes:
    """Canonical JSON bytes: sorted keys, no NaN/inf, UTF-8, trailing newline."""
    return (json.dumps(doc, indent=1, sort_keys=True, allow_nan=False, ensure_ascii=False) + "\n").encode()


def read_json(path: Path, file: str) -> Any:
    """Parse a JSON file (at most MAX_JSON_BYTES; NaN/Infinity refused)."""
    try:
        size = path.stat().st_size
        if size > L.MAX_JSON_BYTES:
            raise MapFormatError(file, f"{size} bytes is larger than the {L.MAX_JSON_BYTES} allowed")
        text = path.read_bytes().decode("utf-8")
        return json.loads(text, parse_constant=_refuse_constant)
    except FileNotFoundError:
        raise MapFormatError(file, "missing file") from None
    except MapFormatError:
        raise
    except UnicodeDecodeError as exc:
        raise MapFormatError(file, f"not UTF-8: {exc}") from None
    except (ValueError, OSError) as exc:
        raise MapFormatError(file, f"invalid JSON: {exc}") from None
    except RecursionError:
        raise MapFormatError(file, "invalid JSON: nested too deeply") from None


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not allowed")


def expect_keys(obj: Any, file: str, what: str, required: set[str], optional: set[str] = frozenset()) -> dict:
    """``obj`` must be a JSON object with all ``required`` keys and no others but ``optional``."""
    if not isinstance(obj, dict):
        raise MapFormatError(file, f"{what} must be a JSON object, got {type(obj).__name__}")
    missing = required - set(obj)
    if missing:
        raise MapFormatError(file, f"{what} is missing {sorted(missing)}")
    unknown = set(obj) - required - set(optional)
    if unknown:
        raise MapFormatError(file, f"{what} has unknown keys {sorted(unknown)}")
    return obj


def _number(x: Any, file: str, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise MapFormatError(file, f"{what} must be a finite number, got {x!r}")
    return float(x)


# ----------------------------------------------------------------------------- images.json


def pose_to_json(T: Pose) -> dict:
    q = T.quat_xyzw()
    return {
        "translation": [float(v) for v in T.t],
        "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


def pose_from_json(obj: Any, file: str, what: str) -> Pose:
    expect_keys(obj, file, what, {"translation", "rotation"})
    t = obj["translation"]
    if not isinstance(t, list) or len(t) != 3:
        raise MapFormatError(file, f"{what}.translation must be a list of 3 numbers, got {t!r}")
    t = [_number(v, file, f"{what}.translation") for v in t]
    r = expect_keys(obj["rotation"], file, f"{what}.rotation", {"x", "y", "z", "w"})
    q = np.array([_number(r[k], file, f"{what}.rotation.{k}") for k in "xyzw"])
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > L.QUAT_NORM_TOL:
        raise MapFormatError(
            file, f"{what} is not rigid: rotation quaternion has norm {norm:.9g}, expected 1"
        )
    return Pose.from_quat_xyzw(q, np.array(t))


def camera_from_json(obj: Any, file: str, what: str) -> Camera:
    expect_keys(obj, file, what, {"model", "width", "height", "params"})
    for k in ("width", "height"):
        if isinstance(obj[k], bool) or not isinstance(obj[k], int):
            raise MapFormatError(file, f"bad camera params: {what}.{k} must be an integer, got {obj[k]!r}")
    if not isinstance(obj["params"], list) or not isinstance(obj["model"], str):
        raise MapFormatError(file, f"bad camera params: {what} needs a model string and a params list")
    for v in obj["params"]:
        _number(v, file, f"{what}.params")
    try:
        return Camera.from_dict(obj)
    except ValueError as exc:
        raise MapFormatError(file, f"bad camera params: {what}: {exc}") from None


IMAGE_KEYS = {"name", "file", "camera", "T_map_cam", "timestamp"}


def image_to_json(im) -> dict:
    return {
        "name": im.name,
        "file": im.file,
        "camera": im.camera.to_dict(),
        "T_map_cam": pose_to_json(im.T_map_cam),
        "timestamp": None if im.timestamp is None else float(im.timestamp),
    }


def image_entry_from_json(obj: Any, i: int) -> tuple[str, Camera, Pose, float | None]:
    """Decode entry ``i`` of images.json -> (name, camera, T_map_cam, timestamp)."""
    file = L.IMAGES_JSON
    expect_keys(obj, file, f"images[{i}]", IMAGE_KEYS)
    name = obj["name"]
    problem = L.path_problem(name)
    if problem:
        raise MapFormatError(file, f"images[{i}] name is unsafe: {problem}")
    if obj["file"] != name:
        raise MapFormatError(
            file, f"images[{i}] ({name!r}): file is {obj['file']!r}, v1 requires file == name"
        )
    label = f"images[{i}] ({name!r})"
    camera = camera_from_json(obj["camera"], file, f"{label}.camera")
    T = pose_from_json(obj["T_map_cam"], file, f"{label}.T_map_cam")
    ts = obj["timestamp"]
    ts = None if ts is None else _number(ts, file, f"{label}.timestamp")
    return name, camera, T, ts
