"""Turning what a robot holds (a path, encoded bytes, an RGB array) into an upload part.

Arrays are encoded to PNG here, with zlib and struct only (no OpenCV or Pillow on robots).
"""
from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import Union

import numpy as np

__all__ = ["ImageInput", "encode_png", "encode_image"]

#: A query image: a file path, the encoded PNG/JPEG bytes, or an (H, W, 3) uint8 RGB array.
ImageInput = Union[str, os.PathLike, bytes, bytearray, memoryview, np.ndarray]

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_JPEG_MAGIC = b"\xff\xd8\xff"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(image: np.ndarray, level: int = 6) -> bytes:
    """Encode an (H, W, 3) uint8 RGB (or (H, W) uint8 grey) array as a PNG file.

    Lossless, 8 bits per channel, no interlacing, filter type 0 on every row.
    """
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {a.dtype}")
    if a.ndim == 3 and a.shape[2] == 3:
        color_type = 2
    elif a.ndim == 2:
        color_type = 0
    else:
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {a.shape}")
    h, w = a.shape[:2]
    if h == 0 or w == 0:
        raise ValueError(f"image is empty ({w}x{h})")
    rows = np.ascontiguousarray(a).reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0)
    return (_PNG_MAGIC + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw, level))
            + _chunk(b"IEND", b""))


def _kind(data: bytes) -> str | None:
    if data[:8] == _PNG_MAGIC:
        return "png"
    if data[:3] == _JPEG_MAGIC:
        return "jpeg"
    return None


def encode_image(image: ImageInput) -> tuple[str, bytes, str]:
    """-> (file name, encoded bytes, content type) for the multipart ``image`` part.

    Paths and bytes must hold a PNG or JPEG file (sent as is); arrays are encoded to PNG.
    """
    if isinstance(image, np.ndarray):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"image array must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}"
            )
        return "image.png", encode_png(image), "image/png"
    if isinstance(image, (bytes, bytearray, memoryview)):
        name, data = "image", bytes(image)
    elif isinstance(image, (str, os.PathLike)):
        path = Path(image)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"{path}: cannot read image ({exc.strerror or exc})") from None
        name = path.name
    else:
        raise TypeError(
            f"image must be a path, bytes or an (H, W, 3) uint8 array, got {type(image).__name__}"
        )
    kind = _kind(data)
    if kind is None:
        raise ValueError(f"{name}: not a PNG or JPEG file (starts with {data[:8]!r})")
    if "." not in name:
        name = f"{name}.{'png' if kind == 'png' else 'jpg'}"
    return name, data, f"image/{kind}"
