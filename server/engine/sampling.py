"""Bilinear sampling of (C, H, W) feature maps at sub-pixel positions, with gradients.

Pixel convention: the centre of the top-left cell is (0, 0) (OpenCV). Gradients are central
differences over one cell, ``(f(u + 1) - f(u - 1)) / 2`` of the bilinear interpolant (as in
PixLoc), which are smooth across cell borders unlike the exact derivative of the interpolant.
"""
from __future__ import annotations

import numpy as np


def check_feature_map(fmap: np.ndarray, name: str = "feature map") -> np.ndarray:
    """(C, H, W) float32 (or float16) -> the same array, checked."""
    if not isinstance(fmap, np.ndarray) or fmap.ndim != 3:
        raise ValueError(f"{name} must be a (C, H, W) array, got {getattr(fmap, 'shape', None)}")
    if fmap.dtype not in (np.float32, np.float16):
        raise ValueError(f"{name} must be float32 or float16, got {fmap.dtype}")
    return fmap


def _gather(flat: np.ndarray, width: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """flat (C, H*W), integer x, y (N,) -> (N, C) float32. A map stored cell-major (``flat.T``
    contiguous, as ``networks.DenseFeatureNet`` returns them) is gathered by rows: C values
    in one read per point instead of C scattered ones (5x faster at C = 16-32)."""
    if flat.T.flags.c_contiguous:
        return np.take(flat.T, y * width + x, axis=0).astype(np.float32, copy=False)
    return np.take(flat, y * width + x, axis=1).T.astype(np.float32, copy=False)


def _cell(uv: np.ndarray, w: int, h: int, margin: float):
    """The bilinear cell of each point ``uv`` (N, 2) cell coordinates in a ``w`` x ``h`` map
    -> valid (N,) (finite, at least ``margin`` cells inside), the cell's below-left corner
    x0, y0 (N,) int64 (clamped: the last cell for points on or past the border) and the
    weights ax, ay (N, 1) float32 towards x0 + 1, y0 + 1."""
    uv = np.asarray(uv, dtype=np.float64)
    finite = np.all(np.isfinite(uv), axis=1)
    u = np.where(finite, uv[:, 0], 0.0)
    v = np.where(finite, uv[:, 1], 0.0)
    valid = finite & (u >= margin) & (u <= w - 1 - margin) & (v >= margin) & (v <= h - 1 - margin)
    u = np.clip(u, 0.0, w - 1.0)
    v = np.clip(v, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(u).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(v).astype(np.int64), max(h - 2, 0))
    ax = (u - x0)[:, None].astype(np.float32)
    ay = (v - y0)[:, None].astype(np.float32)
    return valid, x0, y0, ax, ay


def sample(fmap: np.ndarray, uv: np.ndarray, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear values of ``fmap`` (C, H, W) at ``uv`` (N, 2) float64 cell coordinates.

    -> values (N, C) float32 and valid (N,) bool: finite and at least ``margin`` cells inside
    the map (values of invalid points are those of the nearest border cell).
    """
    c, h, w = fmap.shape
    valid, x0, y0, ax, ay = _cell(uv, w, h, margin)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    flat = fmap.reshape(c, h * w)
    if c > 1:  # full (N, C) weights: see sample_with_gradient
        ax, ay = (np.repeat(a, c, axis=1) for a in (ax, ay))
    top = _gather(flat, w, x0, y0) * (1 - ax) + _gather(flat, w, x1, y0) * ax
    bot = _gather(flat, w, x0, y1) * (1 - ax) + _gather(flat, w, x1, y1) * ax
    return top * (1 - ay) + bot * ay, valid


#: The cells (dx, dy) from the one below-left of a point's bilinear cell that its value and
#: its four neighbours one cell away read (a 4 x 4 patch without its corners).
_PATCH = ((0, -1), (1, -1), (-1, 0), (0, 0), (1, 0), (2, 0),
          (-1, 1), (0, 1), (1, 1), (2, 1), (0, 2), (1, 2))


def sample_with_gradient(
    fmap: np.ndarray, uv: np.ndarray, margin: float = 2.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> values (N, C), gradients (N, C, 2) = d value / d (u, v), valid (N,).

    ``margin`` must be >= 1 for the central differences to stay inside the map. The five
    bilinear samples (the point and one cell left, right, up and down) share their weights
    and 12 cells (``_PATCH``), gathered once; values of invalid points are those of clamped
    cells.
    """
    if margin < 1.0:
        raise ValueError(f"margin must be >= 1 cell for gradients, got {margin}")
    c, h, w = fmap.shape
    n = len(uv)
    valid, x0, y0, ax, ay = _cell(uv, w, h, margin)
    xs = np.clip(x0[None] + np.array([d[0] for d in _PATCH])[:, None], 0, w - 1)
    ys = np.clip(y0[None] + np.array([d[1] for d in _PATCH])[:, None], 0, h - 1)
    cells = _gather(fmap.reshape(c, h * w), w, xs.reshape(-1), ys.reshape(-1)).reshape(len(_PATCH), n, c)
    p = dict(zip(_PATCH, cells))
    # the weights as full (N, C) arrays: numpy multiplies same-shape float32 arrays ~3x faster
    # than it broadcasts an (N, 1) column over them (the same numbers)
    ax, ay = (np.repeat(a, c, axis=1) for a in (ax, ay))
    bx, by = 1 - ax, 1 - ay
    hx, hy = 0.5 * ay, 0.5 * by  # the halves of the central differences, on the weights

    def row(dx, dy):  # the horizontal lerp of row y0 + dy between columns x0 + dx, x0 + dx + 1
        return p[dx, dy] * bx + p[dx + 1, dy] * ax

    r0, r1 = row(0, 0), row(0, 1)
    # d/du: the bilinear value one cell right minus one cell left, per row, then lerped in v
    du0 = (p[1, 0] - p[-1, 0]) * bx + (p[2, 0] - p[0, 0]) * ax
    du1 = (p[1, 1] - p[-1, 1]) * bx + (p[2, 1] - p[0, 1]) * ax
    grad = np.empty((n, c, 2), dtype=np.float32)
    grad[:, :, 0] = du0 * hy + du1 * hx
    # d/dv: one cell down minus one cell up, the rows y0 - 1 ... y0 + 2 lerped in v
    grad[:, :, 1] = (r1 - row(0, -1)) * hy + (row(0, 2) - r0) * hx
    return r0 * by + r1 * ay, grad, valid


def sample_scalar(cmap: np.ndarray | None, uv: np.ndarray) -> np.ndarray:
    """Bilinear values of an (H, W) map at ``uv`` (N, 2) -> (N,) float32; ones when None."""
    if cmap is None:
        return np.ones(len(uv), dtype=np.float32)
    vals, _ = sample(cmap[None], uv, 0.0)
    return vals[:, 0]
