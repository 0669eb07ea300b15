"""Which map points an image sees: projection and z-buffers, one implementation.

Used by the map builder's co-visibility (``mapstore.build.covis``), the engine's keypoint
lifting and reference sampling (``server.engine.init`` / ``extract``) and the baselines'
keypoint lifting (``evaluation.baselines.lifting``).

- ``project_points``: map points -> pixels, depths and a validity mask (in front, inside the
  image by a margin).
- ``zbuffer``: the nearest depth per cell of a grid over the image. Cell ``(cy, cx)`` holds the
  points with ``cx = floor((u + 0.5) / cell)`` (pixel centres at integers, OpenCV), so
  ``cell=1`` is a per-pixel buffer and ``cell=4`` a quarter-resolution one. A splat radius
  ``r`` (one, or one per point) makes a point cover the (2 r + 1)^2 cells around its own (a
  min filter of the per-cell minimum equals splatting every point, and is cheaper).
- ``ZBuffer.filled``: empty cells take the nearest depth of their neighbourhood.
- ``nearest_points``: which point is the nearest of each occupied cell.
numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Camera
from .pose import Pose

__all__ = ["ZBuffer", "min_filter", "nearest_points", "project_points", "zbuffer"]


def project_points(points_map: np.ndarray, camera: Camera, T_map_cam: Pose, margin: float = 0.0,
                   min_depth: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map points (N, 3) -> uv (N, 2) float64 pixels, depth (N,) float64 (camera z), valid
    (N,) bool: in front of the camera (and deeper than ``min_depth``), inside the image by
    ``margin`` pixels."""
    p_cam = T_map_cam.inverse().transform(points_map)
    uv, valid = camera.project(p_cam)
    if margin:
        valid &= camera.in_image(uv, margin)
    if min_depth > 0:
        valid &= p_cam[:, 2] > min_depth
    return uv, p_cam[:, 2], valid


def min_filter(buf: np.ndarray, r: int) -> np.ndarray:
    """Min over a (2 r + 1)^2 window of a (h, w) array (separable; outside counts as +inf)."""
    if r <= 0:
        return buf
    out = buf
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        p = np.pad(out, pad, mode="constant", constant_values=np.inf)
        n = out.shape[axis]
        acc = p.take(np.arange(0, n), axis=axis)
        for k in range(1, 2 * r + 1):
            acc = np.minimum(acc, p.take(np.arange(k, k + n), axis=axis))
        out = acc
    return out


@dataclass(frozen=True)
class ZBuffer:
    """``depth`` (h, w): the nearest depth per cell (the dtype of the depths given), +inf where
    no point falls; ``cell``: its cell size in image pixels."""

    depth: np.ndarray
    cell: float

    def cells(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> (N,) int64 flat cell index (clipped into the grid)."""
        h, w = self.depth.shape
        cx = np.clip(np.floor((uv[:, 0] + 0.5) / self.cell).astype(np.int64), 0, w - 1)
        cy = np.clip(np.floor((uv[:, 1] + 0.5) / self.cell).astype(np.int64), 0, h - 1)
        return cy * w + cx

    def lookup(self, uv: np.ndarray) -> np.ndarray:
        """The buffer's depth at pixels (N, 2) -> (N,) (+inf where the cell is empty)."""
        return self.depth.reshape(-1)[self.cells(uv)]

    def filled(self, radius: int = 1) -> "ZBuffer":
        """Empty cells take the nearest depth within ``radius`` cells; occupied ones keep theirs."""
        near = min_filter(self.depth, radius)
        return ZBuffer(np.where(np.isfinite(self.depth), self.depth, near), self.cell)


def zbuffer(uv: np.ndarray, depth: np.ndarray, size: tuple[int, int], cell: float = 1.0,
            radius: int | np.ndarray = 0) -> ZBuffer:
    """The nearest ``depth`` (N,) per cell of the points at pixels ``uv`` (N, 2) of an image of
    ``size`` (W, H) (give only the valid points); ``radius``: splat radius in cells, one or (N,)
    int (one per point)."""
    uv = np.asarray(uv)
    z = np.asarray(depth)
    if uv.ndim != 2 or uv.shape[1] != 2 or z.shape != (len(uv),):
        raise ValueError(f"uv must be (N, 2) and depth (N,), got {uv.shape} and {z.shape}")
    if not cell > 0:
        raise ValueError(f"cell must be > 0, got {cell}")
    w = max(1, int(np.ceil(size[0] / cell)))
    h = max(1, int(np.ceil(size[1] / cell)))
    out = ZBuffer(np.full((h, w), np.inf, dtype=z.dtype if z.dtype.kind == "f" else np.float64),
                  float(cell))
    idx = out.cells(uv)
    radii = np.broadcast_to(np.asarray(radius, dtype=np.int64), z.shape)
    buf = out.depth
    for r in np.unique(radii):
        sel = radii == r
        b = np.full(h * w, np.inf, dtype=buf.dtype)
        np.minimum.at(b, idx[sel], z[sel])
        buf = np.minimum(buf, min_filter(b.reshape(h, w), int(r)))
    return ZBuffer(buf, out.cell)


def nearest_points(cells: np.ndarray, depth: np.ndarray, zb: ZBuffer) -> tuple[np.ndarray, np.ndarray]:
    """For the points of a splat-free ``zb`` (their ``cells`` = ``zb.cells(uv)`` and ``depth``):
    -> (cell ids (K,), point indices (K,)) of the nearest point of each occupied cell (of equal
    depths, the first point)."""
    front = np.flatnonzero(depth == zb.depth.reshape(-1)[cells])
    occupied, first = np.unique(cells[front], return_index=True)
    return occupied, front[first]
