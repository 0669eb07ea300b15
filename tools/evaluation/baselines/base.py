"""What every Table I row is: ``localize(image_rgb, camera) -> (T_map_cam | None, info)``.

``info`` is a JSON-able dict; keys the evaluation reads when present:
``references`` (retrieved database image names, best first), ``timings_ms`` (per stage),
``message`` (why it failed), ``num_inliers`` / ``num_points``.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from cloudvision_vps.geometry import Camera, Pose


class Row(Protocol):
    key: str
    label: str
    map_points: int | None  # points of the 3D map the row uses (None: it uses none)

    def localize(self, image_rgb: np.ndarray, camera: Camera) -> tuple[Pose | None, dict]:
        ...


def decode_image(data: bytes, where: str = "image") -> np.ndarray:
    """Encoded PNG/JPEG bytes -> (H, W, 3) uint8 RGB; ValueError naming ``where`` if undecodable."""
    from cloudvision_vps.geometry.imagefile import decode_image as decode

    return decode(data, where)


def check_query(image_rgb: np.ndarray, camera: Camera) -> np.ndarray:
    """Check a query image against its camera: (H, W, 3) uint8 of the camera's size."""
    img = np.asarray(image_rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"query image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
    if (img.shape[1], img.shape[0]) != camera.size:
        raise ValueError(f"query image is {img.shape[1]}x{img.shape[0]}, camera is {camera.width}x{camera.height}")
    return img
