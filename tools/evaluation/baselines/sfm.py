"""The SfM map of the *dense alignment on an SfM map* row: points triangulated from the
database images with their known poses (COLMAP's "triangulate with known poses", SIFT flavour).

Recipe:
1. RootSIFT on every database image;
2. pairs: each image with its ``neighbours`` nearest database images (camera centres closer
   than ``max_pair_distance_m``, optical axes within ``max_pair_angle_deg``);
3. mutual-NN + ratio matches per pair, kept when the Sampson distance to the epipolar geometry
   given by the known poses is below ``epipolar_px``;
4. tracks: the kept matches are joined by union-find over (image, keypoint); a track with two
   keypoints in one image is dropped;
5. each track is triangulated with ``cv2.triangulatePoints`` from its two observations whose
   viewing rays make the widest angle (batched per image pair); it is kept when that angle is
   at least ``min_angle_deg`` and the point lies in front of both cameras within ``reproj_px``;
   its observations (the co-visibility) are the track's images where it reprojects within
   ``reproj_px``, and at least ``min_track`` of them are required.

Small baselines give poor depth (depth error ~ z^2 * sigma / (f * baseline)); the widest-angle
pair and the angle filter are what keeps the map usable.

The result is a ``MapData`` with the same database images (names, cameras, poses, image files)
as the input map, the triangulated points, their colours and the co-visibility CSR.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .base import decode_image
from .features import Features, extract_sift, match_mutual_ratio, undistort_pixels

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SfmConfig:
    max_keypoints: int = 4096
    ratio: float = 0.8
    neighbours: int = 5  # pairs per image
    max_pair_distance_m: float = 3.0
    max_pair_angle_deg: float = 60.0
    epipolar_px: float = 2.0  # Sampson distance
    reproj_px: float = 2.0
    min_angle_deg: float = 1.5
    min_track: int = 2


def select_pairs(poses: Sequence[Pose], cfg: SfmConfig) -> list[tuple[int, int]]:
    """(i, j) with i < j: each image with its nearest co-oriented neighbours."""
    if len(poses) < 2:
        return []
    C = np.stack([T.t for T in poses])
    Z = np.stack([T.R[:, 2] for T in poses])
    dist = np.linalg.norm(C[:, None] - C[None], axis=2)
    ang = np.degrees(np.arccos(np.clip(Z @ Z.T, -1.0, 1.0)))
    ok = (dist <= cfg.max_pair_distance_m) & (ang <= cfg.max_pair_angle_deg)
    np.fill_diagonal(ok, False)
    pairs = set()
    for i in range(len(poses)):
        cand = np.flatnonzero(ok[i])
        for j in cand[np.argsort(dist[i, cand])][: cfg.neighbours]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def _projection(T_map_cam: Pose, K: np.ndarray) -> np.ndarray:
    T = T_map_cam.inverse()
    return K @ np.hstack([T.R, T.t[:, None]])


def _reproj_error(X: np.ndarray, T_map_cam: Pose, K: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """-> (pixel error (N,), depth (N,)) of map points X (N, 3) in an undistorted pinhole view."""
    pc = T_map_cam.inverse().transform(X)
    z = pc[:, 2]
    proj = (pc @ K.T)[:, :2] / np.where(np.abs(z) < 1e-9, 1e-9, z)[:, None]
    return np.linalg.norm(proj - uv, axis=1), z


def _sampson(uv_a: np.ndarray, uv_b: np.ndarray, F: np.ndarray) -> np.ndarray:
    xa = np.hstack([uv_a, np.ones((len(uv_a), 1))])
    xb = np.hstack([uv_b, np.ones((len(uv_b), 1))])
    Fxa, Ftxb = xa @ F.T, xb @ F
    num = np.sum(xb * Fxa, axis=1) ** 2
    den = Fxa[:, 0] ** 2 + Fxa[:, 1] ** 2 + Ftxb[:, 0] ** 2 + Ftxb[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-12))


def _fundamental(T_a: Pose, K_a: np.ndarray, T_b: Pose, K_b: np.ndarray) -> np.ndarray:
    from cloudvision_vps.geometry import skew

    T_b_a = T_b.inverse() @ T_a  # camera a -> camera b
    E = skew(T_b_a.t) @ T_b_a.R
    return np.linalg.inv(K_b).T @ E @ np.linalg.inv(K_a)


class _UnionFind:
    def __init__(self, n: int):
        self.parent = np.arange(n)

    def find(self, x: int) -> int:
        p = self.parent
        root = x
        while p[root] != root:
            root = p[root]
        while p[x] != root:
            p[x], x = root, p[x]
        return root

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _world_bearings(uv: np.ndarray, T_map_cam: Pose, K: np.ndarray) -> np.ndarray:
    """(N, 2) undistorted pixels -> (N, 3) unit viewing rays in the map frame."""
    rays = np.hstack([uv, np.ones((len(uv), 1))]) @ np.linalg.inv(K).T
    rays = rays @ T_map_cam.R.T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _tracks(edges: list[tuple[int, int]], image_of: np.ndarray, num_nodes: int) -> list[np.ndarray]:
    """Union-find over match edges -> consistent tracks (node arrays, one node per image)."""
    uf = _UnionFind(num_nodes)
    for a, b in edges:
        uf.union(a, b)
    groups: dict[int, set[int]] = {}
    for a, b in edges:
        groups.setdefault(uf.find(a), set()).update((a, b))
    out = []
    for nodes in groups.values():
        n = np.array(sorted(nodes))
        if len(np.unique(image_of[n])) == len(n):
            out.append(n)
    return out


def triangulate_map(map_data, config: SfmConfig = SfmConfig(),
                    images_rgb: Sequence[np.ndarray] | None = None):
    """Build the SfM ``MapData`` from ``map_data``'s database images and poses (see module doc)."""
    import cv2

    from cloudvision_vps.mapstore.format import MapData

    cfg = config
    imgs = images_rgb if images_rgb is not None else [
        decode_image(im.data, f"map image {im.name}") for im in map_data.images]
    cams: list[Camera] = [im.camera for im in map_data.images]
    poses: list[Pose] = [im.T_map_cam for im in map_data.images]
    Ks = [c.K for c in cams]
    feats: list[Features] = [extract_sift(rgb, cfg.max_keypoints) for rgb in imgs]
    offset = np.concatenate([[0], np.cumsum([len(f) for f in feats])]).astype(np.int64)
    image_of = np.repeat(np.arange(len(feats)), np.diff(offset))
    uv_all = np.concatenate([undistort_pixels(c, f.keypoints) for c, f in zip(cams, feats)]
                            or [np.zeros((0, 2))]).reshape(-1, 2)
    bearing = np.concatenate([_world_bearings(uv_all[offset[i]:offset[i + 1]], poses[i], Ks[i])
                              for i in range(len(feats))] or [np.zeros((0, 3))]).reshape(-1, 3)
    # ---- pairwise matches, verified against the known epipolar geometry
    pairs = select_pairs(poses, cfg)
    edges: list[tuple[int, int]] = []
    for i, j in pairs:
        m = match_mutual_ratio(feats[i].descriptors, feats[j].descriptors, cfg.ratio)
        if len(m) == 0:
            continue
        na, nb = offset[i] + m[:, 0], offset[j] + m[:, 1]
        ok = _sampson(uv_all[na], uv_all[nb], _fundamental(poses[i], Ks[i], poses[j], Ks[j])) <= cfg.epipolar_px
        edges.extend(zip(na[ok].tolist(), nb[ok].tolist()))
    tracks = _tracks(edges, image_of, int(offset[-1]))
    # ---- per track: the widest-angle observation pair
    best: dict[tuple[int, int], list[tuple[int, int, int]]] = {}  # (img a, img b) -> (track, node a, node b)
    for t, nodes in enumerate(tracks):
        cosang = bearing[nodes] @ bearing[nodes].T
        a, b = np.unravel_index(np.argmin(cosang), cosang.shape)
        if np.degrees(np.arccos(np.clip(cosang[a, b], -1, 1))) < cfg.min_angle_deg:
            continue
        na, nb = (nodes[a], nodes[b]) if image_of[nodes[a]] < image_of[nodes[b]] else (nodes[b], nodes[a])
        best.setdefault((int(image_of[na]), int(image_of[nb])), []).append((t, int(na), int(nb)))
    points, obs_img = [], []
    for (i, j), items in best.items():
        _, na, nb = (np.array(x) for x in zip(*items))
        Xh = cv2.triangulatePoints(_projection(poses[i], Ks[i]), _projection(poses[j], Ks[j]),
                                   uv_all[na].T.astype(np.float64), uv_all[nb].T.astype(np.float64))
        w = np.where(np.abs(Xh[3]) > 1e-12, Xh[3], np.nan)
        X = (Xh[:3] / w).T
        for (t, _, _), x in zip(items, X):
            if not np.all(np.isfinite(x)):
                continue
            nodes = tracks[t]
            seen = []
            for n in nodes:
                im = int(image_of[n])
                err, z = _reproj_error(x[None], poses[im], Ks[im], uv_all[n][None])
                if z[0] > 0 and err[0] <= cfg.reproj_px:
                    seen.append(im)
            if i in seen and j in seen and len(seen) >= cfg.min_track:
                points.append(x)
                obs_img.append(seen)
    P = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    rows: list[list[int]] = [[] for _ in imgs]
    for pid, seen in enumerate(obs_img):
        for im in seen:
            rows[im].append(pid)
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
    indices = np.array([p for r in rows for p in r], dtype=np.int32)
    colors = _sample_colors(P, obs_img, imgs, poses, cams)
    meta = {
        "source": "sfm-triangulation", "parent_source": map_data.metadata.get("source"),
        "build": {"pairs": len(pairs), "matches": len(edges), "tracks": len(tracks), **cfg.__dict__},
    }
    log.info("SfM map: %d images, %d pairs, %d tracks, %d points", len(imgs), len(pairs), len(tracks), len(P))
    return MapData(points=P, images=list(map_data.images), covis_indptr=indptr,
                   covis_indices=indices, colors=colors, metadata=meta)


def _sample_colors(P, obs_img, imgs, poses, cams) -> np.ndarray:
    """(N, 3) uint8 colour of each point from its first observing image."""
    out = np.zeros((len(P), 3), np.uint8)
    for pid, seen in enumerate(obs_img):
        im = seen[0]
        uv, ok = cams[im].project(poses[im].inverse().transform(P[pid:pid + 1]))
        if ok[0]:
            u, v = np.rint(uv[0]).astype(int)
            out[pid] = imgs[im][v, u]
    return out
