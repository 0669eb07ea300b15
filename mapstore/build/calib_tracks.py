"""Feature tracks over the database images for the calibration refinement.

SIFT keypoints (OpenCV) per database image, matched between co-visible pairs (the pairs that
share the most map points, from the map's co-visibility), ratio test, then RANSAC on the
fundamental matrix, which does not depend on the calibration being refined. Matches are joined
into tracks (connected components over (image, keypoint)); a track that holds two keypoints of
one image is dropped (a wrong match somewhere in it).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class Tracks:
    """Observations: image index, track index and pixel (OpenCV centre convention)."""

    image: np.ndarray   # (M,) int
    track: np.ndarray   # (M,) int, 0..num_tracks-1
    uv: np.ndarray      # (M, 2) float64
    num_tracks: int
    num_pairs: int

    def subset(self, keep: np.ndarray) -> "Tracks":
        """Observations ``keep`` (bool (M,)); tracks renumbered, those left with < 2 dropped."""
        img, trk, uv = self.image[keep], self.track[keep], self.uv[keep]
        cnt = np.bincount(trk, minlength=self.num_tracks)
        ok = cnt[trk] >= 2
        img, trk, uv = img[ok], trk[ok], uv[ok]
        uniq, trk = np.unique(trk, return_inverse=True)
        return Tracks(img, trk, uv, len(uniq), self.num_pairs)


def _gray(data: bytes) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError("cannot decode a database image")
    return img


def covisible_pairs(map_data, per_image: int = 5, min_overlap: float = 0.15) -> list[tuple[int, int]]:
    """Each image with the ``per_image`` others sharing the largest fraction of its co-visible
    map points (at least ``min_overlap`` of the smaller set)."""
    n = map_data.num_images
    sets = [np.asarray(map_data.covisible(i)) for i in range(n)]
    pairs = set()
    for i in range(n):
        scores = []
        for j in range(n):
            if j == i or len(sets[i]) == 0 or len(sets[j]) == 0:
                continue
            inter = len(np.intersect1d(sets[i], sets[j], assume_unique=True))
            scores.append((inter / min(len(sets[i]), len(sets[j])), j))
        scores.sort(reverse=True)
        for s, j in scores[:per_image]:
            if s >= min_overlap:
                pairs.add((min(i, j), max(i, j)))
    return sorted(pairs)


def detect(images, max_features: int = 2000):
    """SIFT per image -> list of (uv (K, 2) float64, descriptors (K, 128) float32)."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=max_features)
    out = []
    for im in images:
        kp, desc = sift.detectAndCompute(_gray(im.data), None)
        uv = np.array([p.pt for p in kp], np.float64).reshape(-1, 2)
        out.append((uv, desc if desc is not None else np.zeros((0, 128), np.float32)))
    return out


def match(feats, pairs, ratio: float = 0.8, ransac_px: float = 4.0, min_matches: int = 15):
    """-> list of (i, j, idx_i (K,), idx_j (K,)) keypoint indices after the ratio test and
    RANSAC on the fundamental matrix."""
    import cv2

    bf = cv2.BFMatcher(cv2.NORM_L2)
    out = []
    for i, j in pairs:
        (pi, di), (pj, dj) = feats[i], feats[j]
        if len(di) < 8 or len(dj) < 8:
            continue
        knn = bf.knnMatch(di, dj, k=2)
        good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
        if len(good) < min_matches:
            continue
        a = np.array([m.queryIdx for m in good])
        b = np.array([m.trainIdx for m in good])
        _, mask = cv2.findFundamentalMat(pi[a], pj[b], cv2.FM_RANSAC, ransac_px, 0.999)
        if mask is None:
            continue
        keep = mask.ravel().astype(bool)
        if keep.sum() >= min_matches:
            out.append((i, j, a[keep], b[keep]))
    return out


def build_tracks(feats, matches) -> Tracks:
    """Connected components of the match graph over (image, keypoint) nodes (scipy); a
    component with two keypoints in one image is dropped."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    offsets = np.cumsum([0] + [len(f[0]) for f in feats])
    if not matches:
        return Tracks(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), 0, 0)
    u = np.concatenate([offsets[i] + a for i, j, a, b in matches])
    v = np.concatenate([offsets[j] + b for i, j, a, b in matches])
    n = int(offsets[-1])
    g = coo_matrix((np.ones(len(u)), (u, v)), shape=(n, n))
    _, label = connected_components(g, directed=False)
    used = np.unique(np.r_[u, v])
    roots = label[used]
    image = np.searchsorted(offsets, used, side="right") - 1
    key = roots.astype(np.int64) * (len(feats) + 1) + image
    _, first, cnt = np.unique(key, return_index=True, return_counts=True)
    ok = ~np.isin(roots, np.unique(roots[first[cnt > 1]]))
    used, roots, image = used[ok], roots[ok], image[ok]
    _, track = np.unique(roots, return_inverse=True)
    uv = np.concatenate([f[0] for f in feats])[used]
    t = Tracks(image.astype(int), track.astype(int).ravel(), uv, int(track.max(initial=-1)) + 1,
               len(matches))
    return t.subset(np.ones(len(t.image), bool))


def database_tracks(map_data, max_features: int = 2000, per_image: int = 5) -> Tracks:
    """Detect, match the co-visible pairs, join into tracks."""
    pairs = covisible_pairs(map_data, per_image)
    feats = detect(map_data.images, max_features)
    matches = match(feats, pairs)
    if not matches:
        raise ValueError("no pair of database images has enough verified SIFT matches")
    tr = build_tracks(feats, matches)
    log.info("calibration tracks: %d pairs of %d matched, %d tracks, %d observations",
             len(matches), len(pairs), tr.num_tracks, len(tr.image))
    return tr
