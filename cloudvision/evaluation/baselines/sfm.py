"""The SfM map of the *dense alignment on an SfM map* row: points triangulated from the
database images with their known poses (COLMAP's "triangulate with known poses", SIFT flavour).

Recipe:
1. RootSIFT on every database image;
2. pairs: each image with its ``neighbours`` nearest database images (camera centres closer
   than ``max_pair_distance_m``, optical axes within ``max_pair_angle_deg``);
3. mutual-NN + ratio matches per pair, kept when the Sampson distance to the epipolar geometry
   given by the known poses is below ``epipolar_px``;
4. ``cv2.triangulatePoints`` per pair; a point is kept when it lies in front of both cameras,
   its reprojection error is below ``reproj_px`` in both and the triangulation angle is at
   least ``min_angle_deg``;
5. tracks: the kept pairwise matches are joined by union-find over (image, keypoint); a track
   with two keypoints in one image is dropped; the track's point is the mean of its pairwise
   points; its observations (the co-visibility) are the images where it reprojects within
   ``reproj_px``; points seen by fewer than ``min_track`` images are dropped.

The result is a ``MapData`` with the same database images (names, cameras, poses, image files)
as the input map, the triangulated points, their colours and the co-visibility CSR.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cloudvision.geometry import Camera, Pose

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
    from cloudvision.geometry import skew

    T_b_a = T_b.inverse() @ T_a  # camera a -> camera b
    E = skew(T_b_a.t) @ T_b_a.R
    return np.linalg.inv(K_b).T @ E @ np.linalg.inv(K_a)


def triangulate_pair(
    uv_a: np.ndarray, uv_b: np.ndarray, T_a: Pose, K_a: np.ndarray, T_b: Pose, K_b: np.ndarray,
    cfg: SfmConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate matched undistorted pixels (N, 2) of two posed views.

    -> (X (N, 3) float64 map points, ok (N,) bool after the epipolar, depth, reprojection and
    angle filters).
    """
    import cv2

    uv_a = np.asarray(uv_a, dtype=np.float64).reshape(-1, 2)
    uv_b = np.asarray(uv_b, dtype=np.float64).reshape(-1, 2)
    if len(uv_a) == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    ok = _sampson(uv_a, uv_b, _fundamental(T_a, K_a, T_b, K_b)) <= cfg.epipolar_px
    Xh = cv2.triangulatePoints(_projection(T_a, K_a), _projection(T_b, K_b), uv_a.T, uv_b.T)
    w = Xh[3]
    ok &= np.abs(w) > 1e-12
    X = (Xh[:3] / np.where(ok, w, 1.0)).T
    ea, za = _reproj_error(X, T_a, K_a, uv_a)
    eb, zb = _reproj_error(X, T_b, K_b, uv_b)
    ok &= (za > 0) & (zb > 0) & (ea <= cfg.reproj_px) & (eb <= cfg.reproj_px)
    ra, rb = X - T_a.t, X - T_b.t
    cosang = np.sum(ra * rb, 1) / np.maximum(np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1), 1e-12)
    ok &= np.degrees(np.arccos(np.clip(cosang, -1, 1))) >= cfg.min_angle_deg
    return X, ok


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


def triangulate_map(map_data, config: SfmConfig = SfmConfig(),
                    images_rgb: Sequence[np.ndarray] | None = None):
    """Build the SfM ``MapData`` from ``map_data``'s database images and poses (see module doc)."""
    from cloudvision.mapstore.format import MapData

    cfg = config
    imgs = images_rgb if images_rgb is not None else [
        decode_image(im.data, f"map image {im.name}") for im in map_data.images]
    cams: list[Camera] = [im.camera for im in map_data.images]
    poses: list[Pose] = [im.T_map_cam for im in map_data.images]
    Ks = [c.K for c in cams]
    feats: list[Features] = [extract_sift(rgb, cfg.max_keypoints) for rgb in imgs]
    uvs = [undistort_pixels(c, f.keypoints) for c, f in zip(cams, feats)]
    offset = np.concatenate([[0], np.cumsum([len(f) for f in feats])])
    uf = _UnionFind(int(offset[-1]))
    edges: list[tuple[int, int, np.ndarray]] = []  # (node a, node b, point) per kept match
    pairs = select_pairs(poses, cfg)
    for i, j in pairs:
        m = match_mutual_ratio(feats[i].descriptors, feats[j].descriptors, cfg.ratio)
        if len(m) == 0:
            continue
        X, ok = triangulate_pair(uvs[i][m[:, 0]], uvs[j][m[:, 1]], poses[i], Ks[i], poses[j], Ks[j], cfg)
        for (a, b), x in zip(m[ok], X[ok]):
            na, nb = int(offset[i] + a), int(offset[j] + b)
            uf.union(na, nb)
            edges.append((na, nb, x))
    image_of = np.repeat(np.arange(len(feats)), np.diff(offset))
    tracks: dict[int, list[np.ndarray]] = {}
    nodes_of: dict[int, set[int]] = {}
    for na, nb, x in edges:
        root = uf.find(na)
        tracks.setdefault(root, []).append(x)
        nodes_of.setdefault(root, set()).update((na, nb))
    points, obs_img = [], []
    for root, xs in tracks.items():
        nodes = sorted(nodes_of[root])
        ims = image_of[nodes]
        if len(np.unique(ims)) != len(ims):
            continue  # two keypoints of one image: inconsistent track
        X = np.mean(xs, axis=0)
        seen = []
        for n, im in zip(nodes, ims):
            err, z = _reproj_error(X[None], poses[im], Ks[im], uvs[im][n - offset[im]][None])
            if z[0] > 0 and err[0] <= cfg.reproj_px:
                seen.append(int(im))
        if len(seen) >= cfg.min_track:
            points.append(X)
            obs_img.append(seen)
    P = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    rows: list[list[int]] = [[] for _ in imgs]
    for pid, seen in enumerate(obs_img):
        for im in seen:
            rows[im].append(pid)
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
    indices = np.array([p for r in rows for p in sorted(r)], dtype=np.int32)
    colors = _sample_colors(P, obs_img, imgs, poses, cams)
    meta = {
        "source": "sfm-triangulation", "parent_source": map_data.metadata.get("source"),
        "build": {"pairs": len(pairs), "tracks": len(tracks), **cfg.__dict__},
    }
    log.info("SfM map: %d images, %d pairs, %d points", len(imgs), len(pairs), len(P))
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
