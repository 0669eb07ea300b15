"""Ground truth of the moving-objects worlds: which map points lie on movers.

``scout/labels/NNNNNN.label`` (SemanticKITTI: uint32 per velodyne point, semantic id in the low
16 bits, 0 = static) says which LiDAR returns hit a mover. A map point built from the scans
(a voxel centroid) is dynamic when most of the raw returns in its voxel are: ``map_labels``
redoes the voxel grid of ``mapstore.build.voxel`` (cubes ``floor(p / voxel)``, the grid every
map point's centroid lies in) over the labelled returns.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def read_labels(world: Path, index: int) -> np.ndarray:
    """(N,) uint32 labels of scout scan ``index``."""
    path = Path(world) / "scout" / "labels" / f"{index:06d}.label"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no labels (only the *-moving scenarios write them)")
    return np.fromfile(path, "<u4")


def _keys(points: np.ndarray, voxel: float) -> np.ndarray:
    q = np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64) + (1 << 20)
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


def map_labels(world: Path, points: np.ndarray, voxel: float) -> np.ndarray:
    """(M,) float: the fraction of the raw scout returns in each map point's voxel that hit a
    mover (NaN: no labelled return in that voxel, e.g. a map built from other data)."""
    from cloudvision_vps.mapstore.readers.kitti import read_kitti

    rec = read_kitti(Path(world) / "scout")
    keys, dyn = [], []
    for i, f in enumerate(rec.frames):
        pts, _ = f.lidar.load()
        lab = read_labels(world, i)
        if len(lab) != len(pts):
            raise ValueError(f"scan {i}: {len(lab)} labels for {len(pts)} points")
        T = f.T_world_lidar()
        keys.append(_keys(T.transform(pts), voxel))
        dyn.append((lab & 0xFFFF) != 0)
    k, d = np.concatenate(keys), np.concatenate(dyn)
    uk, inv = np.unique(k, return_inverse=True)
    frac = np.bincount(inv, weights=d, minlength=len(uk)) / np.bincount(inv, minlength=len(uk))
    mk = _keys(points, voxel)
    pos = np.clip(np.searchsorted(uk, mk), 0, len(uk) - 1)
    return np.where(uk[pos] == mk, frac[pos], np.nan)


def removal_scores(frac_before: np.ndarray, kept: np.ndarray) -> dict:
    """Scores of a removal: ``frac_before`` (N,) = ``map_labels`` of the map points before
    it, ``kept`` (N,) bool. Dynamic = most returns in the voxel on a mover."""
    dyn = np.nan_to_num(frac_before, nan=0.0) >= 0.5
    return {"points": int(len(kept)), "dynamic": int(dyn.sum()), "static": int((~dyn).sum()),
            "dynamic_removed_pct": round(100.0 * float((~kept[dyn]).mean()) if dyn.any() else 100.0, 3),
            "static_kept_pct": round(100.0 * float(kept[~dyn].mean()) if (~dyn).any() else 100.0, 3),
            "dynamic_left": int((kept & dyn).sum()), "static_removed": int((~kept & ~dyn).sum())}
