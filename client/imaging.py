"""Turning what a robot holds (a path, encoded bytes, an RGB array) into an upload part.

Queries go as JPEG (quality 90) unless told otherwise: a 640x480 frame is about 7x smaller
than lossless PNG and encodes faster (README, "Query images"). ``image_format="png"`` keeps
them lossless. The encoders are ``cloudvision_vps.geometry.imagefile`` (PNG with numpy + zlib,
JPEG with Pillow, imported on first use).
"""
from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Union

import numpy as np

from cloudvision_vps.geometry.imagefile import (
    DEFAULT_JPEG_QUALITY, check_jpeg_quality, encode_jpeg, encode_png, image_kind,
)

__all__ = ["ImageInput", "IMAGE_FORMATS", "DEFAULT_JPEG_QUALITY", "encode_png", "encode_jpeg",
           "encode_image"]

#: A query image: a file path, the encoded PNG/JPEG bytes, or an (H, W, 3) uint8 RGB array.
ImageInput = Union[str, os.PathLike, bytes, bytearray, memoryview, np.ndarray]
#: ``image_format`` values: what arrays are encoded to, and whether PNG files are transcoded.
IMAGE_FORMATS = ("jpeg", "png")


def _png_to_rgb(data: bytes, name: str) -> np.ndarray:
    from cloudvision_vps.geometry.imagefile import _pillow

    Image = _pillow()
    try:
        with Image.open(io.BytesIO(data)) as im:
            return np.asarray(im.convert("RGB"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{name}: cannot decode the PNG ({exc})") from None


def encode_image(image: ImageInput, image_format: str = "jpeg",
                 quality: int = DEFAULT_JPEG_QUALITY) -> tuple[str, bytes, str]:
    """-> (file name, encoded bytes, content type) for the multipart ``image`` part.

    ``image_format="jpeg"`` (default): arrays and PNG files are encoded as JPEG of
    ``quality``; JPEG files are sent as they are (never re-encoded). ``"png"``: arrays are
    encoded as lossless PNG, files are sent as they are. Paths and bytes must hold a PNG or
    JPEG file.
    """
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    quality = check_jpeg_quality(quality)
    if isinstance(image, np.ndarray):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"image array must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}"
            )
        if image_format == "png":
            return "image.png", encode_png(image), "image/png"
        return "image.jpg", encode_jpeg(image, quality), "image/jpeg"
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
    kind = image_kind(data)
    if kind is None:
        raise ValueError(f"{name}: not a PNG or JPEG file (starts with {data[:8]!r})")
    if kind == "png" and image_format == "jpeg":
        data, kind = encode_jpeg(_png_to_rgb(data, name), quality), "jpeg"
        name = f"{Path(name).stem or 'image'}.jpg"
    if "." not in name:
        name = f"{name}.{'png' if kind == 'png' else 'jpg'}"
    return name, data, f"image/{kind}"
