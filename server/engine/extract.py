"""Dense features: the query's (one network pass) and the database images' cached samples.

At ingest, every database image's co-visible map points are projected into it, spread over
the image (round robin over grid cells) up to a cap, and the features and confidences of
each level are sampled there (bilinear) and stored in float16. At query time no database
image is ever run through the network again (PixLoc recomputes them for every query).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.geometry.zbuffer import project_points

from .networks import DenseFeatures
from .sampling import sample, sample_scalar


@dataclass(frozen=True)
class ReferenceSamples:
    """Cached samples of one database image: ``point_ids`` (n,) int32 into the map points,
    ``features`` per level (n, C_l) float16, ``confidence`` (n, L) float16."""

    point_ids: np.ndarray
    features: list
    confidence: np.ndarray


def spread_subsample(uv: np.ndarray, size: tuple[int, int], k: int, rng: np.random.Generator,
                     cells: tuple[int, int] = (32, 24)) -> np.ndarray:
    """Indices of at most ``k`` of the points ``uv`` (N, 2), taken round robin over a grid of
    ``cells`` over an image of ``size`` (W, H) so that they cover the image evenly."""
    n = len(uv)
    if n <= k:
        return np.arange(n)
    w, h = size
    cx = np.clip((uv[:, 0] + 0.5) * cells[0] / w, 0, cells[0] - 1).astype(np.int64)
    cy = np.clip((uv[:, 1] + 0.5) * cells[1] / h, 0, cells[1] - 1).astype(np.int64)
    cell = cy * cells[0] + cx
    order = rng.permutation(n)
    cell_o = cell[order]
    srt = np.argsort(cell_o, kind="stable")
    sorted_cells = cell_o[srt]
    first = np.searchsorted(sorted_cells, sorted_cells, side="left")
    rank = np.empty(n, dtype=np.int64)
    rank[srt] = np.arange(n) - first
    pick = np.lexsort((np.arange(n), rank))[:k]
    return np.sort(order[pick])


def reference_samples(dense: DenseFeatures, camera: Camera, T_map_cam: Pose, points: np.ndarray,
                      point_ids: np.ndarray, max_points: int, rng: np.random.Generator,
                      margin: float = 2.0) -> ReferenceSamples:
    """Sample a database image's features at its co-visible points.

    points (N, 3) float32 map points; point_ids (n,) int co-visible ids (covis CSR row)."""
    ids = np.asarray(point_ids, dtype=np.int64)
    uv, _, valid = project_points(points[ids], camera, T_map_cam, min_depth=1e-3)
    for cam_l in dense.cameras:  # keep points inside every level by ``margin`` cells
        uv_l, ok = cam_l.project(T_map_cam.inverse().transform(points[ids]))
        valid &= ok & cam_l.in_image(uv_l, margin)
    ids, uv = ids[valid], uv[valid]
    keep = spread_subsample(uv, camera.size, max_points, rng)
    ids = ids[keep]
    p_cam = T_map_cam.inverse().transform(points[ids])
    feats, confs = [], []
    for f, c, cam_l in zip(dense.features, dense.confidences, dense.cameras):
        uv_l, _ = cam_l.project(p_cam)
        vals, _ = sample(f, uv_l)
        feats.append(vals.astype(np.float16))
        confs.append(sample_scalar(c, uv_l))
    conf = np.stack(confs, 1).astype(np.float16) if confs else np.zeros((len(ids), 0), np.float16)
    return ReferenceSamples(ids.astype(np.int32), feats, conf)
