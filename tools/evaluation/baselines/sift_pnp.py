"""*SIFT + PnP-RANSAC on the LiDAR map*: the classical hloc-style pipeline.

Ingest: SIFT (RootSIFT) on every database image; each keypoint lifted to 3D through the map
(``lifting.lift_keypoints`` on the image's co-visible points); keypoints without 3D dropped.
Query: SIFT; global retrieval of the top-k database images; mutual-NN + ratio matching against
each; 2D-3D correspondences pooled; PnP-RANSAC through the engine's one implementation
(``server.engine.pnp.solve_pnp``): PoseLib's LO-RANSAC + non-linear refinement in the query
camera's own model by default, OpenCV's USAC MAGSAC++ (+ LM on the inliers) with
``pnp_method="magsac"``. Any camera model of the geometry core works.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .base import check_query, decode_image
from .features import Features, extract_sift, match_mutual_ratio
from .lifting import lift_keypoints
from .retrieval import Retriever

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SiftPnPConfig:
    top_k: int = 3  # database images matched per query
    max_keypoints: int = 4096  # SIFT keypoints per image
    ratio: float = 0.8  # Lowe's ratio test (on distances)
    lift_radius_px: float = 1.5  # a map point must land this close to a keypoint
    occlusion_tol_m: float = 0.03  # ... and at most max(this, rel * depth) behind the front
    occlusion_tol_rel: float = 0.02
    pnp_method: str = "poselib"  # server.engine.pnp.PNP_METHODS ("magsac": OpenCV USAC MAGSAC++)
    ransac_px: float = 4.0  # RANSAC inlier threshold (pixels)
    ransac_iters: int = 10000
    ransac_confidence: float = 0.9999
    min_inliers: int = 12  # fewer inliers -> failure
    refine: bool = True  # OpenCV: LM refinement on the inliers (PoseLib always refines)
    seed: int = 0  # RANSAC seed (runs are reproducible)

    def pnp_options(self):
        from cloudvision_vps.server.engine.pnp import PnPOptions

        return PnPOptions(method=self.pnp_method, threshold_px=self.ransac_px,
                          min_inliers=self.min_inliers, max_iterations=self.ransac_iters,
                          confidence=self.ransac_confidence, refine=self.refine, seed=self.seed)


@dataclass
class _DbEntry:
    name: str
    T_map_cam: Pose
    features: Features  # only the lifted keypoints
    xyz: np.ndarray  # (K, 3) float64 map points of those keypoints


def solve_pnp(xyz: np.ndarray, uv: np.ndarray, camera: Camera, cfg: SiftPnPConfig
              ) -> tuple[Pose | None, np.ndarray, str]:
    """PnP-RANSAC on (N, 3) map points and (N, 2) pixels of ``camera`` (as observed).

    -> (T_map_cam or None, inlier mask (N,) bool, message).
    """
    from cloudvision_vps.server.engine.pnp import solve_pnp as engine_pnp

    sol, msg = engine_pnp(xyz, uv, camera, cfg.pnp_options())
    if sol is None:
        return None, np.zeros(len(xyz), bool), msg
    return sol.T_cam_map.inverse(), sol.inliers, ""


class SiftPnP:
    """The SIFT + PnP-RANSAC row over a map (LiDAR map by default)."""

    key = "sift"
    label = "SIFT + PnP-RANSAC on the LiDAR map"

    def __init__(self, entries: list[_DbEntry], retriever: Retriever, map_points: int,
                 config: SiftPnPConfig = SiftPnPConfig()):
        self.entries, self.retriever, self.map_points, self.config = entries, retriever, map_points, config

    @classmethod
    def from_map(cls, map_data, retriever: Retriever, config: SiftPnPConfig = SiftPnPConfig(),
                 images_rgb: Sequence[np.ndarray] | None = None) -> "SiftPnP":
        """Ingest: SIFT and lifting on every database image; the retriever is fitted if needed."""
        imgs = images_rgb if images_rgb is not None else [
            decode_image(im.data, f"map image {im.name}") for im in map_data.images]
        if not retriever.fitted:
            retriever.fit(imgs)
        points = np.asarray(map_data.points, dtype=np.float64)
        entries, lifted = [], 0
        for i, (im, rgb) in enumerate(zip(map_data.images, imgs)):
            f = extract_sift(rgb, config.max_keypoints)
            xyz, ok = lift_keypoints(
                f.keypoints, points[map_data.covisible(i)], im.T_map_cam, im.camera,
                config.lift_radius_px, config.occlusion_tol_m, config.occlusion_tol_rel,
            )
            entries.append(_DbEntry(im.name, im.T_map_cam, f.subset(ok), xyz[ok]))
            lifted += int(ok.sum())
        log.info("SIFT+PnP ingest: %d images, %d lifted keypoints", len(entries), lifted)
        return cls(entries, retriever, map_data.num_points, config)

    def localize(self, image_rgb: np.ndarray, camera: Camera) -> tuple[Pose | None, dict]:
        check_query(image_rgb, camera)
        cfg, t = self.config, {}
        t0 = time.perf_counter()
        idx, _ = self.retriever.topk(image_rgb, cfg.top_k)
        t1 = time.perf_counter()
        q = extract_sift(image_rgb, cfg.max_keypoints)
        uv_q = q.keypoints
        t2 = time.perf_counter()
        xyz, uv = [], []
        for i in idx:
            e = self.entries[int(i)]
            m = match_mutual_ratio(q.descriptors, e.features.descriptors, cfg.ratio)
            xyz.append(e.xyz[m[:, 1]])
            uv.append(uv_q[m[:, 0]])
        xyz = np.concatenate(xyz) if xyz else np.zeros((0, 3))
        uv = np.concatenate(uv) if uv else np.zeros((0, 2))
        t3 = time.perf_counter()
        T, inliers, msg = solve_pnp(xyz, uv, camera, cfg)
        t4 = time.perf_counter()
        t.update(retrieval=1e3 * (t1 - t0), extract=1e3 * (t2 - t1), match=1e3 * (t3 - t2),
                 pnp=1e3 * (t4 - t3))
        info = {
            "references": [self.entries[int(i)].name for i in idx],
            "num_matches": int(len(xyz)), "num_inliers": int(inliers.sum()), "pnp": cfg.pnp_method,
            "timings_ms": t,
        }
        if msg:
            info["message"] = msg
        return T, info
