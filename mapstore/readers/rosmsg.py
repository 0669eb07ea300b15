"""Decoding of ROS sensor messages: PointCloud2 (with per-point time) and Image/CompressedImage.

Per-point time: the first PointCloud2 field named ``t``, ``time``, ``timestamp``,
``timestamps``, ``time_stamp`` or ``offset_time`` is read. Integer fields are nanoseconds
(Ouster ``t``, Livox ``offset_time``), float fields seconds; values are made relative to the
message's header stamp (float values nearer the stamp than zero are absolute stamps, as Hesai
and some RoboSense drivers write them; Velodyne's ``time`` is already relative and may be
negative when the stamp is the end of the sweep).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .recording import RecordingError

_PC2_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
TIME_FIELDS = ("t", "time", "timestamp", "timestamps", "time_stamp", "offset_time")


@dataclass
class Cloud:
    """A decoded scan: finite points (N, 3) float32 in the sensor frame, intensity (N,)
    float32 or None, per-point time (N,) float64 in seconds relative to the header stamp or
    None when the message has no time field."""

    points: np.ndarray
    intensity: np.ndarray | None
    times: np.ndarray | None


def time_field(msg) -> str | None:
    names = {f.name for f in msg.fields}
    return next((n for n in TIME_FIELDS if n in names), None)


def decode_pointcloud2(msg, where: str, stamp: float | None = None) -> Cloud:
    """sensor_msgs/PointCloud2 -> Cloud. ``stamp``: the header stamp (s), used to make
    absolute per-point stamps relative."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise RecordingError(where, f"PointCloud2 lacks x/y/z fields (has {sorted(fields)})")
    end = ">" if msg.is_bigendian else "<"
    tname = time_field(msg)
    names, formats, offsets = [], [], []
    for n in ("x", "y", "z", "intensity", tname):
        if n is not None and n in fields:
            f = fields[n]
            if f.datatype not in _PC2_TYPES:
                raise RecordingError(where, f"field {n} has unknown datatype {f.datatype}")
            names.append(n)
            formats.append(end + _PC2_TYPES[f.datatype])
            offsets.append(f.offset)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    data = np.frombuffer(msg.data, dtype=np.uint8) if isinstance(msg.data, (bytes, bytearray, memoryview)) \
        else np.asarray(msg.data, dtype=np.uint8)
    if msg.width * msg.height == 0:
        raise RecordingError(where, "scan is empty")
    if msg.row_step * msg.height > data.size or msg.point_step * msg.width > msg.row_step:
        raise RecordingError(where, f"PointCloud2 data has {data.size} bytes, header needs "
                             f"{msg.row_step * msg.height}")
    rows = data[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)
    if msg.row_step != msg.point_step * msg.width:
        rows = np.ascontiguousarray(rows[:, : msg.point_step * msg.width])
    arr = rows.reshape(-1).view(dt)
    pts = np.stack([arr["x"], arr["y"], arr["z"]], -1).astype(np.float32)
    ok = np.all(np.isfinite(pts), axis=1)
    if not np.any(ok):
        raise RecordingError(where, "scan has no finite points")
    inten = arr["intensity"].astype(np.float32)[ok] if "intensity" in names else None
    times = None
    if tname is not None:
        raw = arr[tname][ok]
        if raw.dtype.kind in "iu":
            times = raw.astype(np.float64) * 1e-9
        else:
            times = raw.astype(np.float64)
            med = float(np.median(times)) if times.size else 0.0
            if stamp is not None and abs(med - stamp) < abs(med):  # nearer the stamp than 0
                times = times - stamp
        if not np.all(np.isfinite(times)):
            raise RecordingError(where, f"per-point time field {tname!r} has non-finite values")
    return Cloud(pts[ok], inten, times)


# ------------------------------------------------------------------------------- images
#: Raw encodings kept as grey (single channel); every other one is converted to colour.
_GREY = ("mono8", "mono16", "8UC1", "16UC1")


def _image_view(msg, where: str):
    """A contiguous view of a raw Image (rosbags-image assumes step == width * pixel)."""
    from rosbags.image.image import ImageFormatError, to_cvtype

    try:
        bits, _, typestr, nchan = to_cvtype(msg.encoding)
    except ImageFormatError:
        raise RecordingError(where, f"unsupported image encoding {msg.encoding!r}") from None
    row = msg.width * nchan * np.dtype(typestr).itemsize
    if msg.encoding in ("nv12", "nv21"):  # planar: 1.5 rows of bytes per image row
        need = row * msg.height * 3 // 2
        data = np.asarray(msg.data, np.uint8)
        if data.size < need:
            raise RecordingError(where, "image data shorter than the encoding needs")
        return msg, data[:need]
    data = np.asarray(msg.data, np.uint8)
    step = msg.step or row
    if step < row or data.size < step * (msg.height - 1) + row:
        raise RecordingError(where, f"image data ({data.size} bytes, step {msg.step}) too short "
                             f"for {msg.width}x{msg.height} {msg.encoding}")
    if step != row or data.size != row * msg.height:
        data = np.ascontiguousarray(
            np.lib.stride_tricks.as_strided(data, (msg.height, row), (step, 1))).reshape(-1)
    return msg, data


def image_to_bytes(msg, compressed: bool, where: str) -> tuple[bytes, str]:
    """Image/CompressedImage -> (encoded bytes, extension). Compressed JPEG/PNG keep their own
    bytes; raw images (every encoding rosbags-image knows: rgb8, bgr8, mono8, mono16, bayer_*,
    yuv422, ...) are converted to bgr8 (grey ones to mono8) and written as PNG."""
    import cv2

    if compressed:
        data = bytes(msg.data)
        if data[:3] == b"\xff\xd8\xff":
            return data, "jpg"
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return data, "png"
        raise RecordingError(where, f"compressed image is neither JPEG nor PNG "
                             f"(format {getattr(msg, 'format', '')!r})")
    from rosbags.image import ImageError, image_to_cvimage

    msg, data = _image_view(msg, where)
    view = _RawImage(msg, data)
    try:
        img = image_to_cvimage(view, "mono8" if msg.encoding in _GREY else "bgr8")
    except (ImageError, ValueError, TypeError, cv2.error) as exc:
        raise RecordingError(where, f"cannot convert {msg.encoding!r} image: {exc}") from None
    ok, png = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise RecordingError(where, "cannot encode image as PNG")
    return png.tobytes(), "png"


@dataclass
class _RawImage:
    """The fields rosbags-image reads from an Image, with the data made contiguous."""

    msg: object
    data: np.ndarray

    def __getattr__(self, name):
        return getattr(self.msg, name)
