"""Voxel-grid downsampling (numpy) and statistical outlier removal (open3d)."""
from __future__ import annotations

import numpy as np


def voxel_downsample(
    points: np.ndarray, voxel: float, weights: np.ndarray | None = None,
    values: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Average the points of each occupied voxel (cubes of side ``voxel`` metres).

    points (N, 3) float32/float64; weights (N,) float64 (how many raw points each input point
    already stands for, default 1); values (N,) or (N, C) float per-point attributes averaged
    the same way. -> (centroids (M, 3) float64, counts (M,) float64, values (M[, C]) or None).
    Weights make the operation associative: downsampling chunks and then their union gives
    the same centroids as downsampling everything at once.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    if not voxel > 0:
        raise ValueError(f"voxel size must be > 0, got {voxel}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(p),):
        raise ValueError(f"weights must be ({len(p)},), got {w.shape}")
    if len(p) == 0:
        return p.copy(), w.copy(), None if values is None else np.asarray(values, np.float64)[:0]
    q = np.floor(p / voxel).astype(np.int64)
    q -= q.min(axis=0)
    span = q.max(axis=0) + 1
    if np.prod(span.astype(np.float64)) < 2**62:
        key = (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]
        _, inv = np.unique(key, return_inverse=True)
    else:  # astronomically large extent: unique rows instead of a packed key
        _, inv = np.unique(q, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    m = int(inv.max()) + 1
    counts = np.bincount(inv, weights=w, minlength=m)
    cent = np.stack([np.bincount(inv, weights=w * p[:, k], minlength=m) for k in range(3)], -1)
    cent /= counts[:, None]
    out_v = None
    if values is not None:
        v = np.asarray(values, dtype=np.float64)
        if v.shape[0] != len(p):
            raise ValueError(f"values must have {len(p)} rows, got {v.shape}")
        v2 = v.reshape(len(p), -1)
        out_v = np.stack([np.bincount(inv, weights=w * v2[:, k], minlength=m) for k in range(v2.shape[1])], -1)
        out_v /= counts[:, None]
        out_v = out_v.reshape((m,) + v.shape[1:])
    return cent, counts, out_v


def remove_statistical_outliers(points: np.ndarray, nb_neighbors: int = 20,
                                std_ratio: float = 2.0) -> np.ndarray:
    """Indices (K,) int64 of the points (N, 3) kept by open3d's statistical outlier removal:
    a point goes when its mean distance to ``nb_neighbors`` neighbours exceeds the global mean
    by more than ``std_ratio`` standard deviations."""
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    return np.asarray(idx, dtype=np.int64)
