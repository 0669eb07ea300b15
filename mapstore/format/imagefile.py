"""Sniffing encoded image files (PNG, JPEG) without decoding them: kind and pixel size."""
from __future__ import annotations

import struct

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
# JPEG start-of-frame markers (baseline, extended, progressive, lossless, ...); not DHT/JPG/DAC.
_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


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
    raise ValueError(f"not a PNG or JPEG file (starts with {data[:8]!r})")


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
