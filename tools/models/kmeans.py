"""Deterministic numpy k-means (k-means++ seeding) and PCA-whitening for the NetVLAD build."""
from __future__ import annotations

import numpy as np


def kmeans(x: np.ndarray, k: int, seed: int, iterations: int = 30) -> np.ndarray:
    """Cluster ``x`` (N, D) float -> centroids (k, D) float64 (Lloyd, k-means++ seeding)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < k:
        raise ValueError(f"kmeans: need (N >= {k}, D) samples, got {x.shape}")
    rng = np.random.default_rng(seed)
    sq = np.einsum("nd,nd->n", x, x)
    centers = [x[rng.integers(len(x))]]
    d2 = np.maximum(sq - 2 * x @ centers[0] + centers[0] @ centers[0], 0)
    for _ in range(1, k):
        c = x[rng.choice(len(x), p=d2 / d2.sum())] if d2.sum() > 0 else x[rng.integers(len(x))]
        centers.append(c)
        d2 = np.minimum(d2, np.maximum(sq - 2 * x @ c + c @ c, 0))
    centers = np.stack(centers)
    for _ in range(iterations):
        assign = np.argmin(-2 * x @ centers.T + np.einsum("kd,kd->k", centers, centers), axis=1)
        counts = np.bincount(assign, minlength=k)
        sums = np.zeros_like(centers)
        np.add.at(sums, assign, x)
        empty = counts == 0
        centers[~empty] = sums[~empty] / counts[~empty, None]
        if empty.any():  # re-seed empty clusters on the farthest samples
            far = np.argsort(-np.min(sq[:, None] - 2 * x @ centers.T
                                     + np.einsum("kd,kd->k", centers, centers), axis=1))
            centers[empty] = x[far[:empty.sum()]]
    return centers


def assignment_sharpness(x: np.ndarray, centers: np.ndarray) -> float:
    """NetVLAD's alpha: -log(0.01) / mean(d2_second - d2_first) over samples ``x`` (N, D)."""
    d2 = np.sum(x ** 2, 1)[:, None] - 2 * x @ centers.T + np.sum(centers ** 2, 1)[None]
    d2.sort(axis=1)
    return float(-np.log(0.01) / max(np.mean(d2[:, 1] - d2[:, 0]), 1e-12))


def pca_whitening(x: np.ndarray, dim: int, eps_ratio: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Whitening from samples ``x`` (N, F) -> (weight (dim, F), bias (dim,)), y = W x + b.

    Eigenvalues are regularised by ``eps_ratio`` times their mean over the kept ``dim``
    directions, so directions the samples barely span are not blown up.
    """
    x = np.asarray(x, dtype=np.float64)
    if dim > min(x.shape):
        raise ValueError(f"pca_whitening: dim {dim} > min(samples, features) of {x.shape}")
    mean = x.mean(0)
    u, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    eig = s[:dim] ** 2 / max(len(x) - 1, 1)
    vt = vt[:dim]
    biggest = vt[np.arange(dim), np.argmax(np.abs(vt), axis=1)]
    vt = vt * np.where(biggest < 0, -1.0, 1.0)[:, None]  # fix the sign of each direction
    weight = vt / np.sqrt(eig + eps_ratio * eig.mean())[:, None]
    return weight, -weight @ mean
