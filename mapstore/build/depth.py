"""Depth images -> points: back-projection with the DEPTH camera and a flying-pixel filter.

At a depth discontinuity the sensor returns pixels between the foreground and the background
("flying pixels"); back-projected, they sit in front of the true surfaces and bias a map toward
the camera. The filter drops every pixel whose depth differs from one of its 8 neighbours by
more than ``rel_threshold`` times its own depth (and pixels next to invalid ones, whose
neighbourhood is unknown).
"""
from __future__ import annotations

import numpy as np

from cloudvision_vps.geometry import Camera


def flying_pixel_mask(depth: np.ndarray, rel_threshold: float = 0.02, radius: int = 1) -> np.ndarray:
    """(H, W) float depth (0 = invalid) -> (H, W) bool: valid pixels that are not flying
    (every neighbour within ``radius`` is valid and within ``rel_threshold * depth``)."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {d.shape}")
    valid = d > 0
    keep = valid.copy()
    pad = np.pad(d, radius, mode="edge")  # the image border is not an edge
    H, W = d.shape
    tol = rel_threshold * d
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dx == 0 and dy == 0:
                continue
            nb = pad[radius + dy: radius + dy + H, radius + dx: radius + dx + W]
            keep &= (nb > 0) & (np.abs(nb - d) <= tol)
    return keep


def depth_to_points(
    depth: np.ndarray, camera: Camera, flying_threshold: float | None = 0.02,
    min_depth: float = 0.0, max_depth: float = np.inf, stride: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image.

    depth (H, W) float32 metres along the optical axis (0 invalid), ``camera`` the depth
    camera (its size must match). ``flying_threshold`` None disables the filter; ``stride``
    keeps every stride-th pixel in each direction. -> (points (K, 3) float32 in the depth
    camera frame, pixel indices (K, 2) int32 as (u, v)).
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.shape != (camera.height, camera.width):
        raise ValueError(f"depth is {d.shape[1]}x{d.shape[0]} but its camera is "
                         f"{camera.width}x{camera.height}")
    keep = flying_pixel_mask(d, flying_threshold) if flying_threshold else d > 0
    keep &= (d >= min_depth) & (d <= max_depth)
    if stride > 1:
        sub = np.zeros_like(keep)
        sub[::stride, ::stride] = True
        keep &= sub
    v, u = np.nonzero(keep)
    uv = np.stack([u, v], -1)
    rays = camera.unproject(uv.astype(np.float64))
    pts = (rays * d[v, u][:, None]).astype(np.float32)
    return pts, uv.astype(np.int32)
