"""Encoded image files (PNG, JPEG): sniffing, size, encoding and decoding, one implementation.

The lowest layer that needs them: the robot SDK (``client``) encodes queries, the map format
(``mapstore``) reads sizes and writes synthetic images, the server and the evaluation decode.

- ``image_kind`` / ``image_size``: header sniffing, stdlib only (no decoding).
- ``encode_png``: lossless, numpy + zlib only (works on any robot).
- ``encode_jpeg``: Pillow (a base dependency of the SDK; imported on first use).
- ``decode_image``: OpenCV when present (the server's decoder), else Pillow.
"""
from __future__ import annotations

import io
import struct
import zlib

import numpy as np

__all__ = ["PNG_MAGIC", "JPEG_MAGIC", "image_kind", "image_size", "encode_png", "encode_jpeg",
           "decode_image", "check_jpeg_quality", "DEFAULT_JPEG_QUALITY"]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
#: JPEG quality of queries unless told otherwise: 7x smaller than PNG at 640x480 (see README).
DEFAULT_JPEG_QUALITY = 90
# JPEG start-of-frame markers (baseline, extended, progressive, lossless, ...); not DHT/JPG/DAC.
_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


# --------------------------------------------------------------------------- sniffing
def image_kind(data: bytes) -> str | None:
    """'png', 'jpeg' or None (unknown) from the first bytes of an encoded image."""
    if data[:8] == PNG_MAGIC:
        return "png"
    if data[:3] == JPEG_MAGIC:
        return "jpeg"
    return None


def image_size(data: bytes) -> tuple[int, int]:
    """(width, height) in pixels read from a PNG IHDR or a JPEG SOF header.

    Raises ValueError for data that is not a PNG or JPEG, or whose header is damaged.
    """
    kind = image_kind(data)
    if kind == "png":
        # signature (8) + chunk length (4) + b"IHDR" (4) + width (4) + height (4)
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ValueError("PNG without an IHDR chunk")
        w, h = struct.unpack(">II", data[16:24])
        return w, h
    if kind == "jpeg":
        return _jpeg_size(data)
    raise ValueError(f"not a PNG or JPEG file (starts with {bytes(data[:8])!r})")


def _jpeg_size(data: bytes) -> tuple[int, int]:
    i, n = 2, len(data)
    while i < n:
        while i < n and data[i] == 0xFF:  # fill bytes before a marker
            i += 1
        if i >= n:
            break
        marker = data[i]
        i += 1
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # SOI, TEM, RSTn: no length
            continue
        if marker in (0xD9, 0xDA):  # EOI or start of scan before any frame header
            break
        if i + 2 > n:
            break
        (length,) = struct.unpack(">H", data[i : i + 2])
        if length < 2:
            raise ValueError(f"JPEG segment 0x{marker:02X} has length {length}")
        if marker in _SOF_MARKERS:
            if i + 7 > n:
                break
            h, w = struct.unpack(">HH", data[i + 3 : i + 7])
            return w, h
        i += length
    raise ValueError("JPEG without a frame header (SOF)")


# --------------------------------------------------------------------------- encoding
def _check_array(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {a.dtype}")
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"image is empty ({a.shape[1]}x{a.shape[0]})")
    return np.ascontiguousarray(a)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(image: np.ndarray, level: int = 6) -> bytes:
    """Encode an (H, W, 3) uint8 RGB (or (H, W) uint8 grey) array as a PNG file.

    Lossless, 8 bits per channel, no interlacing, filter type 0 on every row; numpy + zlib.
    """
    a = _check_array(image)
    h, w = a.shape[:2]
    rows = a.reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2 if a.ndim == 3 else 0, 0, 0, 0)
    return (PNG_MAGIC + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw, level))
            + _chunk(b"IEND", b""))


def _pillow():
    try:
        from PIL import Image
    except ImportError:
        raise ImportError("JPEG encoding needs Pillow (a dependency of cloudvision-vps: "
                          "pip install pillow), or send PNG (image_format='png')") from None
    return Image


def check_jpeg_quality(quality) -> int:
    """-> ``quality`` as an int; ValueError unless it is an integer in 1..100."""
    if (isinstance(quality, bool) or not isinstance(quality, (int, np.integer))
            or not 1 <= quality <= 100):
        raise ValueError(f"JPEG quality must be an integer in 1..100, got {quality!r}")
    return int(quality)


def encode_jpeg(image: np.ndarray, quality: int = DEFAULT_JPEG_QUALITY) -> bytes:
    """Encode an (H, W, 3) uint8 RGB (or (H, W) grey) array as a baseline JPEG (Pillow,
    4:2:0 chroma subsampling as libjpeg's default; ``quality`` 1..100)."""
    quality = check_jpeg_quality(quality)
    a = _check_array(image)
    buf = io.BytesIO()
    _pillow().fromarray(a).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


# --------------------------------------------------------------------------- decoding
def decode_image(data: bytes, where: str = "image",
                 size: tuple[int, int] | None = None) -> np.ndarray:
    """Encoded PNG/JPEG bytes -> (H, W, 3) uint8 RGB (grey and alpha images converted).

    ``size``: the expected (width, height). ValueError naming ``where`` when the data is
    empty, does not decode, or decodes to another size. OpenCV decodes when it is installed
    (the server), Pillow otherwise.
    """
    if not data:
        raise ValueError(f"{where}: no image data")
    try:
        import cv2
    except ImportError:
        cv2 = None
    if cv2 is not None:
        bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{where}: could not be decoded as PNG or JPEG")
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    else:
        Image = _pillow()
        try:
            with Image.open(io.BytesIO(bytes(data))) as im:
                rgb = np.asarray(im.convert("RGB"))
        except (OSError, ValueError, Image.DecompressionBombError) as exc:
            raise ValueError(f"{where}: could not be decoded as PNG or JPEG ({exc})") from None
    if size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(size):
        raise ValueError(f"{where}: decodes to {rgb.shape[1]}x{rgb.shape[0]}, "
                         f"expected {size[0]}x{size[1]}")
    return rgb
