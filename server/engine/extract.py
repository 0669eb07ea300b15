"""Dense features: the query's (one network pass) and the database images' cached samples.

At ingest, every database image's co-visible map points are projected into it, spread over
the image (round robin over grid cells) up to a cap, and the features and confidences of
each level are sampled there (bilinear); then each sample is averaged with the same point's
samples in the other database images that see it along a similar ray (``fuse_views``) and
stored in float16. At query time no database image is ever run through the network again
(PixLoc recomputes them for every query).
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


#: pairs of samples ``fuse_views`` compares at once (bounds its working memory to ~0.2 GB)
_FUSE_CHUNK = 1 << 21


def fuse_views(point_ids: np.ndarray, indptr: np.ndarray, features: list, confidence: np.ndarray,
               points: np.ndarray, centres: np.ndarray, ray_deg: float, scale: float
               ) -> tuple[list, np.ndarray]:
    """Multi-view reference features: each cached sample's features replaced by the mean of its
    point's samples in the database images that see the point along a ray within ``ray_deg``
    of its own and from a distance within ``scale`` x its own (itself included), renormalised
    to unit length per level; its confidence by their mean.

    One database image's sample carries that image's own errors (its pose, motion blur, rolling
    shutter, exposure); the mean over the images that see the point alike keeps what they
    share (server/engine/README.md, "Multi-view reference features").

    point_ids (R,) int, the samples of image i at rows ``indptr[i]:indptr[i + 1]``; features
    per level (R, C_l); confidence (R, L); points (N, 3) map points; centres (M, 3) the
    images' camera centres. -> features and confidence, same shapes and dtypes. The pairs of
    samples of one point are compared a chunk of points at a time; the accepted ones make a
    sparse (R, R) averaging matrix."""
    from scipy import sparse

    ids = np.asarray(point_ids, np.int64)
    n = len(ids)
    image = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    ray = np.asarray(points, np.float64)[ids] - np.asarray(centres, np.float64)[image]
    dist = np.linalg.norm(ray, axis=1)
    unit = ray / np.maximum(dist, 1e-9)[:, None]
    cos_min = np.cos(np.radians(ray_deg))
    order = np.argsort(ids, kind="stable")            # the samples grouped by point
    sid = ids[order]
    starts = np.flatnonzero(np.r_[True, sid[1:] != sid[:-1]]) if n else np.zeros(0, np.int64)
    counts = np.diff(np.r_[starts, n])
    multi = counts > 1                                 # a point seen once keeps its sample
    g_start, g_count = starts[multi], counts[multi]
    pairs = np.cumsum(g_count ** 2)
    cuts = np.searchsorted(pairs, np.arange(_FUSE_CHUNK, pairs[-1] if len(pairs) else 0, _FUSE_CHUNK))
    rows, cols = [np.arange(n)], [np.arange(n)]       # every sample averages itself
    for g0, g1 in zip(np.r_[0, cuts], np.r_[cuts, len(g_start)]):
        if g1 <= g0:
            continue
        s, c = g_start[g0:g1], g_count[g0:g1]
        pos = np.repeat(s, c) + np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        k = np.repeat(c, c)                            # per sample: its point's sample count
        seg = np.repeat(np.r_[0, np.cumsum(k)[:-1]], k)
        a = order[np.repeat(pos, k)]                   # each sample, against ...
        b = order[np.repeat(np.repeat(s, c), k) + np.arange(len(a)) - seg]  # ... each of its point's
        good = ((a != b) & (np.einsum("nc,nc->n", unit[a], unit[b]) >= cos_min)
                & (dist[b] <= scale * dist[a]) & (dist[a] <= scale * dist[b]))
        rows.append(a[good])
        cols.append(b[good])
    r, c = np.concatenate(rows), np.concatenate(cols)
    W = sparse.csr_matrix((np.ones(len(r), np.float32), (r, c)), shape=(n, n))
    out = []
    for f in features:
        acc = np.asarray(W @ np.asarray(f, np.float32), np.float32)
        out.append((acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-6))
                   .astype(np.asarray(f).dtype))
    cnt = np.asarray(W.sum(axis=1), np.float32).reshape(-1, 1)
    conf = np.asarray(W @ np.asarray(confidence, np.float32), np.float32) / np.maximum(cnt, 1.0)
    return out, conf.astype(np.asarray(confidence).dtype)
