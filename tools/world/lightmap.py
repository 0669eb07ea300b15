"""Baked lighting: irradiance sampled on a barycentric grid over every triangle.

Triangle t with resolution n_t holds (n_t + 1)(n_t + 2) / 2 samples at the barycentric points
(a, b) = (i / n_t, j / n_t), i + j <= n_t (point = A + a (B - A) + b (C - A)), stored at
``offset[t] + i (n_t + 1) - i (i - 1) / 2 + j``. Lookup interpolates linearly inside the grid
cell that holds (a, b). The bake shades each sample with the scene's point lights and hard
shadows (occlusion rays), so rendering needs no per-pixel shadow rays; shadows come out soft
over one grid step (~``spacing`` metres).
"""
from __future__ import annotations

import numpy as np

SPACING = 0.1          # m between samples along the longest edge
MAX_N = 160            # at most this many steps per edge


def resolution(vertices: np.ndarray, triangles: np.ndarray, spacing: float = SPACING,
               max_n: int = MAX_N) -> np.ndarray:
    """(T,) int64 grid steps per triangle from its longest edge."""
    P = vertices[triangles].astype(np.float64)
    edges = np.linalg.norm(P - np.roll(P, 1, axis=1), axis=2).max(1)
    return np.clip(np.ceil(edges / spacing), 1, max_n).astype(np.int64)


def offsets(n: np.ndarray) -> np.ndarray:
    """(T + 1,) int64 start of each triangle's samples."""
    return np.concatenate([[0], np.cumsum((n + 1) * (n + 2) // 2)])


def sample_points(vertices: np.ndarray, triangles: np.ndarray, n: np.ndarray):
    """-> points (S, 3) float32 and unit outward normals (S, 3) float32 of all samples."""
    off = offsets(n)
    P = vertices[triangles].astype(np.float64)                  # (T, 3, 3)
    A, e1, e2 = P[:, 0], P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    nrm = np.cross(e1, e2)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    pts = np.empty((off[-1], 3), np.float32)
    nrms = np.empty((off[-1], 3), np.float32)
    for nv in np.unique(n):
        ii, jj = [], []
        for i in range(nv + 1):
            ii.append(np.full(nv + 1 - i, i))
            jj.append(np.arange(nv + 1 - i))
        a = np.concatenate(ii) / nv
        b = np.concatenate(jj) / nv
        ts = np.nonzero(n == nv)[0]
        g = A[ts, None] + a[None, :, None] * e1[ts, None] + b[None, :, None] * e2[ts, None]
        idx = (off[ts][:, None] + np.arange(len(a))[None]).ravel()
        pts[idx] = g.reshape(-1, 3)
        nrms[idx] = np.repeat(nrm[ts], len(a), axis=0)
    return pts, nrms


def lookup(lightmap: np.ndarray, off: np.ndarray, n: np.ndarray, tri: np.ndarray,
           bary: np.ndarray) -> np.ndarray:
    """Irradiance (N, 3) float32 at hits: tri (N,) ids, bary (N, 2) = (a, b)."""
    nt = np.take(n, tri)
    x = np.clip(bary[:, 0], 0, 1) * nt
    y = np.clip(bary[:, 1], 0, 1) * nt
    i0 = np.minimum(np.floor(x).astype(np.int64), nt - 1)
    j0 = np.minimum(np.floor(y).astype(np.int64), nt - 1 - i0)
    j0 = np.maximum(j0, 0)
    fx, fy = x - i0, y - j0
    upper = fx + fy > 1.0
    base = np.take(off, tri)

    def at(i, j):
        return base + i * (nt + 1) - i * (i - 1) // 2 + j

    # lower cell triangle: (i0, j0), (i0 + 1, j0), (i0, j0 + 1); upper: the opposite corner
    w0 = np.where(upper, fx + fy - 1.0, 1.0 - fx - fy)
    w1 = np.where(upper, 1.0 - fy, fx)             # weight of (i0 + 1, j0)
    w2 = np.where(upper, 1.0 - fx, fy)             # weight of (i0, j0 + 1)
    i_c = np.where(upper, i0 + 1, i0)
    j_c = np.where(upper, j0 + 1, j0)
    ok_c = i_c + j_c <= nt                          # the upper corner exists inside the grid
    c0 = np.take(lightmap, at(i_c, np.where(ok_c, j_c, j0)), axis=0)
    c1 = np.take(lightmap, at(i0 + 1, j0), axis=0)
    c2 = np.take(lightmap, at(i0, j0 + 1), axis=0)
    out = (c0 * w0[:, None] + c1 * w1[:, None] + c2 * w2[:, None]).astype(np.float32)
    return out
