"""Wide-basin initialisation: sparse keypoint matches lifted to 3-D, then PnP-RANSAC.

Dense alignment converges from a few centimetres / degrees; a robot off the scout's path can
be 30 cm / 25 deg from the nearest database image. At ingest each database image's keypoints
(ORB or SIFT) are lifted to 3-D through the map: a depth buffer is rendered from the image's
co-visible points (nearest point per cell, holes filled from the 3 x 3 neighbourhood) and the
keypoint's ray is scaled by it. At query time the query's keypoints are matched to each
reference (ratio test) and go to ``pnp.solve_pnp`` (PoseLib's LO-RANSAC + refinement in the
camera's own model by default; OpenCV's MAGSAC++, USAC_FAST, USAC_DEFAULT or classic RANSAC
with SQPnP on request), seeded, so a query gives the same pose whatever ran before. Its pose
then starts the dense LM.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.geometry.zbuffer import project_points, zbuffer

from .config import Keypoints
from .networks import resize_for
from .pnp import PNP_METHODS, PnPOptions, solve_pnp

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Keypoints3D:
    """Lifted keypoints of one database image: xyz (K, 3) float32 map frame, descriptors
    (K, B) uint8 (ORB) or float32 (SIFT)."""

    xyz: np.ndarray
    descriptors: np.ndarray


@dataclass(frozen=True)
class PnPResult:
    T_cam_map: Pose
    num_inliers: int
    num_matches: int


def _cv2():
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("OpenCV is needed: pip install 'cloudvision-vps[server]'") from exc
    return cv2


def depth_buffer(points: np.ndarray, camera: Camera, T_map_cam: Pose, cell: int):
    """Nearest depth per ``cell`` x ``cell`` pixel block of the points (N, 3) float map frame
    -> (ceil(H / cell), ceil(W / cell)) float32, empty blocks filled from their 3 x 3
    neighbourhood, inf where still empty (``cloudvision_vps.geometry.zbuffer``)."""
    uv, z, ok = project_points(points, camera, T_map_cam)
    return zbuffer(uv[ok], z[ok].astype(np.float32), camera.size, cell).filled(1).depth


class SparseInitializer:
    """Keypoints at ingest (``prepare``) and PnP-RANSAC at query time (``estimate``). The
    detector, count and input size default to the engine config's (``config.Keypoints``)."""

    def __init__(self, kind: str = Keypoints.detector, num_keypoints: int = Keypoints.num_keypoints,
                 ratio: float = 0.85, pnp_method: str = "poselib", threshold_px: float = 4.0,
                 min_inliers: int = 12, max_side: int | None = Keypoints.keypoint_max_side):
        if kind not in ("orb", "sift"):
            raise ValueError(f"unknown keypoints {kind!r}; valid: ['orb', 'sift']")
        if pnp_method not in PNP_METHODS:
            raise ValueError(f"unknown pnp_method {pnp_method!r}; valid: {', '.join(PNP_METHODS)}")
        self.kind, self.num_keypoints, self.ratio = kind, int(num_keypoints), float(ratio)
        self.pnp_method, self.threshold_px = pnp_method, float(threshold_px)
        self.min_inliers = int(min_inliers)
        # 1000 iterations at most, 99.9 % confidence; no OpenCV LM polish (the dense LM follows)
        self.pnp_options = PnPOptions(method=pnp_method, threshold_px=self.threshold_px,
                                      min_inliers=self.min_inliers, max_iterations=1000,
                                      confidence=0.999, refine=False, seed=0)
        self.max_side = max_side
        self._detector = None

    # ------------------------------------------------------------------ keypoints
    def detector(self):
        if self._detector is None:
            cv2 = _cv2()
            if self.kind == "orb":
                self._detector = cv2.ORB_create(nfeatures=self.num_keypoints, fastThreshold=7)
            else:
                self._detector = cv2.SIFT_create(nfeatures=self.num_keypoints)
        return self._detector

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB -> keypoints (K, 2) float64 pixels, descriptors (K, B).
        Detection runs on the image resized to ``max_side`` (if set); keypoints come back in
        the pixels of the full image."""
        cv2 = _cv2()
        small, scale = resize_for(image, self.max_side)
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        kps, desc = self.detector().detectAndCompute(gray, None)
        if desc is None or not kps:
            dt = np.uint8 if self.kind == "orb" else np.float32
            return np.zeros((0, 2)), np.zeros((0, 32 if self.kind == "orb" else 128), dt)
        uv = np.array([k.pt for k in kps], dtype=np.float64)
        return (uv + 0.5) / scale - 0.5, desc

    def prepare(self, image: np.ndarray, camera: Camera, T_map_cam: Pose,
                points: np.ndarray) -> Keypoints3D:
        """Detect and lift a database image's keypoints through its co-visible ``points``
        (n, 3) float map frame; keypoints without a depth are dropped."""
        uv, desc = self.detect(image)
        if len(uv) == 0 or len(points) == 0:
            return Keypoints3D(np.zeros((0, 3), np.float32), desc[:0])
        cell = int(np.clip(np.sqrt(2.0 * camera.width * camera.height / max(len(points), 1)), 2, 16))
        zb = depth_buffer(points, camera, T_map_cam, cell)
        cx = np.clip(((uv[:, 0] + 0.5) // cell).astype(np.int64), 0, zb.shape[1] - 1)
        cy = np.clip(((uv[:, 1] + 0.5) // cell).astype(np.int64), 0, zb.shape[0] - 1)
        z = zb[cy, cx].astype(np.float64)
        ok = np.isfinite(z)
        rays = camera.unproject(uv[ok])
        xyz = T_map_cam.transform(rays * z[ok, None]).astype(np.float32)
        return Keypoints3D(xyz, np.ascontiguousarray(desc[ok]))

    # ------------------------------------------------------------------ matching + PnP
    def match(self, desc_q: np.ndarray, desc_ref: np.ndarray) -> np.ndarray:
        """Ratio-test matches -> (M, 2) int64 pairs (query index, reference index)."""
        if len(desc_q) < 2 or len(desc_ref) < 2:
            return np.zeros((0, 2), np.int64)
        cv2 = _cv2()
        norm = cv2.NORM_HAMMING if self.kind == "orb" else cv2.NORM_L2
        knn = cv2.BFMatcher(norm).knnMatch(desc_q, desc_ref, k=2)
        pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn
                 if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        return np.array(pairs, dtype=np.int64).reshape(-1, 2)

    def match_many(self, desc_q: np.ndarray, refs: list[np.ndarray]) -> list[np.ndarray]:
        """``match`` of the query's descriptors against each of ``refs``, the same pairs.
        SIFT descriptors (OpenCV's: integers in float32, at most 255) go through one matrix
        product per chunk of references: ``|a|^2 + |b|^2 - 2 a.b`` is exact in float32 for
        them (every partial sum an integer below 2^24), so the distances, the nearest two and
        the ratio test are those of the brute-force matcher (15 references: 2-3x faster)."""
        if not (self.kind == "sift" and _exact_l2(desc_q) and all(_exact_l2(r) for r in refs)):
            return [self.match(desc_q, r) for r in refs]
        out: list[np.ndarray] = [np.zeros((0, 2), np.int64)] * len(refs)
        if len(desc_q) < 2:
            return out
        q = np.asarray(desc_q, np.float32)
        qn = np.einsum("ij,ij->i", q, q)
        rows = np.arange(len(q))
        todo = [k for k, r in enumerate(refs) if len(r) >= 2]
        while todo:  # chunks of at most MATCH_COLUMNS reference descriptors (memory)
            chunk, cols = [], 0
            while todo and (not chunk or cols + len(refs[todo[0]]) <= MATCH_COLUMNS):
                chunk.append(todo.pop(0))
                cols += len(refs[chunk[-1]])
            r_all = np.concatenate([np.asarray(refs[k], np.float32) for k in chunk])
            # OpenCV's product: numpy's multi-threaded BLAS spins on a busy machine (3x the CPU)
            d2 = _cv2().gemm(q, r_all, -2.0, None, 0.0, flags=_cv2().GEMM_2_T)
            d2 += qn[:, None]
            d2 += np.einsum("ij,ij->i", r_all, r_all)[None]
            start = 0
            for k in chunk:
                dk = d2[:, start:start + len(refs[k])]
                start += len(refs[k])
                j = np.argmin(dk, axis=1)
                best = dk[rows, j]
                dk[rows, j] = np.inf          # (this reference's columns are not read again)
                second = dk.min(axis=1)
                best = np.sqrt(np.maximum(best, 0.0)).astype(np.float64)
                second = np.sqrt(np.maximum(second, 0.0)).astype(np.float64)
                keep = best < self.ratio * second
                out[k] = np.stack([rows[keep], j[keep]], axis=1).astype(np.int64)
        return out

    def estimate(self, query: tuple[np.ndarray, np.ndarray], camera: Camera,
                 ref: Keypoints3D) -> PnPResult | None:
        """PnP-RANSAC of the query's keypoints ``query`` = ``detect(image)`` against one
        reference's lifted keypoints; None when too few matches or inliers (logged). One
        reference at a time: pooled matches of several can agree on a wrong pose where the
        scene repeats itself, and the dense verification should choose among poses."""
        uv, desc = query
        m = self.match(desc, np.asarray(ref.descriptors))
        return self._pnp(np.asarray(ref.xyz)[m[:, 1]], uv[m[:, 0]], camera)

    def pnp(self, obj: np.ndarray, img: np.ndarray, camera: Camera) -> PnPResult | None:
        """PnP-RANSAC of map points ``obj`` (M, 3) seen at pixels ``img`` (M, 2) of the
        (possibly distorted) ``camera``; None when too few matches or inliers (logged)."""
        return self._pnp(obj, img, camera)

    def _pnp(self, obj: np.ndarray, img: np.ndarray, camera: Camera) -> PnPResult | None:
        sol, why = solve_pnp(obj, img, camera, self.pnp_options)
        if sol is None:
            log.debug("PnP: %s", why)
            return None
        return PnPResult(sol.T_cam_map, sol.num_inliers, sol.num_matches)


#: ``match_many``: reference descriptors per matrix product at most (its (K, cols) float32
#: distances: 40 MB at 1000 query keypoints)
MATCH_COLUMNS = 10000


def _exact_l2(desc: np.ndarray) -> bool:
    """float32 descriptors whose L2 distances are exact in float32 (integers in [0, 255])."""
    d = np.asarray(desc)
    return d.dtype == np.float32 and (d.size == 0 or (
        float(d.min()) >= 0.0 and float(d.max()) <= 255.0 and bool(np.all(d == np.rint(d)))))


class QueryMatches:
    """One query's keypoints and its matches to database images, each computed once per
    query: the per-reference and the pooled PnP reuse them."""

    def __init__(self, init: SparseInitializer, image: np.ndarray, keypoints_of):
        self.init = init
        self._image = image                    # keypoints detected on first use
        self._kq: tuple[np.ndarray, np.ndarray] | None = None
        self._keypoints_of = keypoints_of      # database image id -> Keypoints3D
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._expected: list[int] = []          # matched together on the first need of one ...
        self._ahead: dict[int, np.ndarray] = {}  # ... their pairs, until asked for

    def expect(self, ids) -> None:
        """Database images the query will likely be matched with (the retrieved ones): the
        first ``matches`` of any of them matches all of them at once (``match_many``)."""
        self._expected = [int(i) for i in ids]

    @property
    def keypoints(self) -> tuple[np.ndarray, np.ndarray]:
        """The query's (pixels (K, 2), descriptors (K, B))."""
        if self._kq is None:
            self._kq = self.init.detect(self._image)
        return self._kq

    def matches(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(map points (M, 3), query pixels (M, 2), query keypoint indices (M,)) of the
        ratio-test matches to database image ``i``."""
        if i not in self._cache:
            uv, desc = self.keypoints
            if i in self._expected and i not in self._ahead:
                ids = [j for j in dict.fromkeys(self._expected)
                       if j not in self._cache and j not in self._ahead]
                found = self.init.match_many(
                    desc, [np.asarray(self._keypoints_of(j).descriptors) for j in ids])
                self._ahead.update(zip(ids, found))
            m = self._ahead.pop(i, None)
            ref = self._keypoints_of(i)
            if m is None:
                m = self.init.match(desc, np.asarray(ref.descriptors))
            # (the cache holds the images asked for, in that order: ``consistent`` reads it)
            self._cache[i] = (np.asarray(ref.xyz, np.float64)[m[:, 1]], uv[m[:, 0]], m[:, 0])
        return self._cache[i]

    def correspondences(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(map points (M, 3), query pixels (M, 2)) of the ratio-test matches to image ``i``."""
        return self.matches(i)[:2]

    def consistent(self, camera: Camera, T_cam_map: Pose, threshold_px: float, ids=None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(map points (n, 3), query pixels (n, 2), query keypoint ids (n,)) of the matches to
        the images ``ids`` (None: all matched so far) reprojecting within ``threshold_px`` at
        ``T_cam_map``, each query keypoint once (its first such match)."""
        found = [self.matches(int(i)) for i in (list(self._cache) if ids is None else ids)]
        found = [f for f in found if len(f[0])]
        if not found:
            return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.int64)
        xyz, uv, kq = (np.concatenate([f[k] for f in found]) for k in range(3))
        proj, ok = camera.project(T_cam_map.transform(xyz))
        ok &= np.linalg.norm(proj - uv, axis=1) < threshold_px
        idx = np.flatnonzero(ok)
        _, first = np.unique(kq[idx], return_index=True)
        keep = idx[np.sort(first)]
        return xyz[keep], uv[keep], kq[keep]

    def inliers(self, camera: Camera, T_cam_map: Pose, threshold_px: float, ids=None) -> int:
        """Query keypoints matched in any of the images ``ids`` (None: every image matched so
        far, the same evidence for every pose compared) whose map point projects within
        ``threshold_px`` of it at ``T_cam_map`` (each keypoint counted once): the sparse
        evidence for a pose, independent of the dense features."""
        return len(self.consistent(camera, T_cam_map, threshold_px, ids)[2])

    def pnp(self, ids, camera: Camera) -> PnPResult | None:
        """PnP-RANSAC on the matches to the images ``ids`` pooled (one image: ``estimate``).
        Pool only images of one place: pooled matches of look-alike places can agree on a
        wrong pose."""
        ids = [int(i) for i in ids]
        todo = [i for i in dict.fromkeys(ids) if i not in self._cache and i not in self._ahead
                and i not in self._expected]
        if len(todo) > 1:  # a pool's images matched in one go (``matches`` takes them in order)
            found = self.init.match_many(
                self.keypoints[1], [np.asarray(self._keypoints_of(i).descriptors) for i in todo])
            self._ahead.update(zip(todo, found))
        pairs = [self.correspondences(i) for i in ids]
        if not pairs:
            return None
        return self.init.pnp(np.concatenate([p[0] for p in pairs]),
                             np.concatenate([p[1] for p in pairs]), camera)
