"""Point selection: the map points the references see, deduplicated and capped.

The references' cached samples (``extract.reference_samples``) already hold their co-visible
points with valid depth. Here they are merged in reference rank order (a point seen by
several references keeps the features of the best-ranked one), restricted to points that
project into the query under the initial pose (with some slack) and capped, spread evenly
over the query image.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .extract import spread_subsample


@dataclass(frozen=True)
class Selection:
    """n selected points: ids (n,) int64, xyz (n, 3) float64 map frame, features per level
    (n, C_l) float16, confidence (n, L) float32, source (n,) int64 reference image ids."""

    point_ids: np.ndarray
    xyz: np.ndarray
    features: list
    confidence: np.ndarray
    source: np.ndarray

    def __len__(self) -> int:
        return len(self.point_ids)

    def take(self, idx: np.ndarray) -> "Selection":
        return Selection(self.point_ids[idx], self.xyz[idx], [f[idx] for f in self.features],
                         self.confidence[idx], self.source[idx])


def gather(prepared, reference_ids) -> Selection:
    """Merge the cached samples of ``reference_ids`` (best first) of a PreparedMap."""
    rows = [np.arange(prepared.ref_indptr[i], prepared.ref_indptr[i + 1]) for i in reference_ids]
    src = [np.full(len(r), i, dtype=np.int64) for r, i in zip(rows, reference_ids)]
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    src = np.concatenate(src) if src else np.zeros(0, np.int64)
    ids = np.asarray(prepared.ref_point_ids[rows], dtype=np.int64)
    _, first = np.unique(ids, return_index=True)   # first occurrence = best-ranked reference
    first = np.sort(first)
    rows, src, ids = rows[first], src[first], ids[first]
    return Selection(
        ids,
        np.asarray(prepared.points[ids], dtype=np.float64),
        [np.asarray(f[rows]) for f in prepared.ref_features],
        np.asarray(prepared.ref_conf[rows], dtype=np.float32),
        src,
    )


def select_for_query(sel: Selection, camera: Camera, T_cam_map: Pose, max_points: int,
                     rng: np.random.Generator, slack: float = 0.1) -> Selection:
    """Points in front of the query and inside its image enlarged by ``slack`` (fraction of
    the size) under the initial ``T_cam_map``, at most ``max_points``, spread over the image.
    If none qualifies, the cap is applied to all points (the solver reports the failure)."""
    if len(sel) == 0:
        return sel
    p_cam = T_cam_map.transform(sel.xyz)
    uv, _ = camera.project(p_cam)
    m = slack * max(camera.width, camera.height)
    ok = (p_cam[:, 2] > 1e-3) & camera.in_image(uv, -m) & np.all(np.isfinite(uv), axis=1)
    idx = np.flatnonzero(ok) if np.any(ok) else np.arange(len(sel))
    uv_c = np.clip(uv[idx], -0.5, [camera.width - 0.5, camera.height - 0.5])
    keep = spread_subsample(np.nan_to_num(uv_c), camera.size, max_points, rng)
    return sel.take(idx[keep])
