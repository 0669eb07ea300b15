"""``Localizer``: the recipe. retrieve -> extract -> init -> (select points -> align) per
hypothesis -> verify.

Images are arrays (decode-free): ``(H, W, 3) uint8`` RGB with a ``Camera``. ``options`` is a
mapping of EngineConfig keys overriding the engine's config for one query (model keys and
``keypoints`` excepted: they are fixed when the map is prepared).
"""
from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from typing import Any, Callable, Mapping

import numpy as np

from cloudvision.geometry import Camera

from . import lm, retrieve, select
from .config import EngineConfig
from .factory import Stages, build_stages, keypoint_initializer
from .ingest import prepare_map
from .networks import DenseFeatureNet, GlobalDescriptorNet, check_image, resolve_model
from .prepared import PreparedMap
from .results import LOCALIZED, NOT_LOCALIZED, LocalizationResult, Prior
from .verify import Hypothesis

log = logging.getLogger(__name__)

FIXED_KEYS = ("dense_features", "global_descriptor", "num_threads", "dense_max_side",
              "retrieval_max_side", "keypoints", "num_keypoints", "keypoint_max_side",
              "max_points_per_image",
              "index_type", "ivf_nlist", "pq_m")


class _Timer(dict):
    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self[name] = self.get(name, 0.0) + 1e3 * (time.perf_counter() - t0)


class Localizer:
    def __init__(self, config: EngineConfig, dense: DenseFeatureNet, global_net: GlobalDescriptorNet):
        self.config = config
        self.dense = dense
        self.global_net = global_net
        self.stages = build_stages(config)

    @classmethod
    def from_config(cls, config: EngineConfig | Mapping[str, Any] | None = None) -> "Localizer":
        """Load the ONNX sessions named by the config (registry names or .onnx paths)."""
        if not isinstance(config, EngineConfig):
            config = EngineConfig.from_dict(config)
        dense = DenseFeatureNet(resolve_model(config.dense_features, "dense_features"),
                                config.num_threads, config.dense_max_side)
        glob = GlobalDescriptorNet(resolve_model(config.global_descriptor, "global_descriptor"),
                                   config.num_threads, config.retrieval_max_side)
        return cls(config, dense, glob)

    # ------------------------------------------------------------------ ingest
    def prepare_map(self, map_data, progress: Callable[[int, int], None] | None = None) -> PreparedMap:
        c = self.config
        info = {"dense_features": self.dense.path.name, "global_descriptor": self.global_net.path.name,
                "keypoints": c.keypoints, "dense_max_side": c.dense_max_side,
                "retrieval_max_side": c.retrieval_max_side}
        return prepare_map(map_data, self.dense, self.global_net, keypoint_initializer(c),
                           c.index_type, c.ivf_nlist, c.pq_m, c.max_points_per_image, c.seed,
                           progress, info)

    # ------------------------------------------------------------------ query
    def localize(self, prepared: PreparedMap, image_rgb: np.ndarray, camera: Camera,
                 prior: Prior | None = None, options: Mapping[str, Any] | None = None
                 ) -> LocalizationResult:
        t_start = time.perf_counter()
        check_image(image_rgb, "image_rgb")
        if (image_rgb.shape[1], image_rgb.shape[0]) != (camera.width, camera.height):
            raise ValueError(f"image_rgb is {image_rgb.shape[1]}x{image_rgb.shape[0]}, "
                             f"camera is {camera.width}x{camera.height}")
        st = self._stages(options)
        timer = _Timer()
        with timer("retrieve"):
            refs = self._references(prepared, image_rgb, prior, st)
        names = [prepared.names[i] for i in refs]
        with timer("extract"):
            dense = self.dense(image_rgb, camera)
        with timer("init"):
            hyps = self._hypotheses(prepared, image_rgb, camera, refs, prior, st)
        results, supports, n_points, used = [], [], [], []
        for h in hyps:  # LM from each hypothesis, stopping early at a well-supported one
            with timer("select"):
                sel, levels, h_refs = self._select(prepared, dense, camera, h, refs, st)
            with timer("align"):
                res = lm.align(sel.xyz, levels, h.T_cam_map, st.lm_options)
            with timer("verify"):
                sup = st.verifier.support(sel.xyz, levels[-1], st.lm_options, res)
            results.append(res), supports.append(sup), n_points.append(len(sel))
            used.append([prepared.names[i] for i in h_refs])
            if sup >= st.early_accept_support:
                break
        hyps = hyps[: len(results)]
        with timer("verify"):
            verdict = st.verifier(hyps, results, supports)
        timer["total"] = 1e3 * (time.perf_counter() - t_start)
        details = {"hypotheses": [h.source for h in hyps], "supports": supports,
                   "support": verdict.support, "best": verdict.best,
                   "lm": [(r.status, r.iterations, r.cost) for r in results]}
        if not verdict.localized:
            return LocalizationResult(NOT_LOCALIZED, None, None, verdict.confidence, names,
                                      max(n_points, default=0), dict(timer), verdict.message,
                                      details)
        return LocalizationResult(LOCALIZED, verdict.T_map_cam, verdict.covariance,
                                  verdict.confidence, used[verdict.best], results[verdict.best].num_points,
                                  dict(timer), verdict.message, details)

    # ------------------------------------------------------------------ steps
    def _stages(self, options: Mapping[str, Any] | None) -> Stages:
        if not options:
            return self.stages
        fixed = sorted(set(options) & set(FIXED_KEYS))
        if fixed:
            raise ValueError(f"options {fixed} are fixed when the engine/map is built")
        return build_stages(self.config.replace(**dict(options)))

    def _references(self, prepared: PreparedMap, image, prior: Prior | None, st: Stages) -> list[int]:
        if prior is not None:
            ids = retrieve.references_near_prior(prepared.T_map_cam, prior.T_map_cam,
                                                 st.num_references, st.prior_max_distance_m,
                                                 st.prior_max_angle_deg)
            if len(ids):
                return [int(i) for i in ids]
            log.info("no database image near the prior: falling back to retrieval")
        ids, _ = retrieve.search(prepared.index, self.global_net(image), st.num_references)
        return [int(i) for i in ids]

    def _hypotheses(self, prepared: PreparedMap, image, camera: Camera, refs: list[int],
                    prior: Prior | None, st: Stages) -> list[Hypothesis]:
        hyps = []
        if prior is not None:
            hyps.append(Hypothesis("prior", prior.T_map_cam.inverse()))
        if st.initializer is not None and refs:
            if prepared.info.get("keypoints", st.initializer.kind) != st.initializer.kind:
                raise ValueError(f"map keypoints are {prepared.info['keypoints']!r}, "
                                 f"the engine's {st.initializer.kind!r}")
            for pnp in st.initializer.estimate(image, camera, [prepared.keypoints(i) for i in refs]):
                hyps.append(Hypothesis(f"pnp:{pnp.num_inliers}", pnp.T_cam_map))
        if st.use_reference_hypotheses or not hyps:
            n_ref = 1 if hyps else st.max_hypotheses
            hyps += [Hypothesis(f"reference:{prepared.names[i]}", prepared.T_map_cam[i].inverse())
                     for i in refs[:n_ref]]
        if not hyps:  # no references at all: nothing to start from
            raise ValueError("map has no database images")
        return hyps[: st.max_hypotheses]

    def _select(self, prepared: PreparedMap, dense, camera: Camera, h: Hypothesis,
                retrieved: list[int], st: Stages):
        """Points and levels for one hypothesis: the references nearest to its pose (their
        features resemble the query's most), else the retrieved ones."""
        near = retrieve.references_near_prior(prepared.T_map_cam, h.T_cam_map.inverse(),
                                              st.num_references, st.prior_max_distance_m,
                                              st.prior_max_angle_deg)
        refs = [int(i) for i in near] if len(near) else retrieved
        sel = select.gather(prepared, refs)
        sel = select.select_for_query(sel, camera, h.T_cam_map, st.max_points,
                                      np.random.default_rng(st.seed))
        return sel, self._levels(sel, dense, prepared, st), refs

    def _levels(self, sel: select.Selection, dense, prepared: PreparedMap, st: Stages) -> list[lm.Level]:
        if tuple(dense.strides) != tuple(prepared.strides):
            raise ValueError(f"map was prepared with strides {list(prepared.strides)}, "
                             f"the dense model has {list(dense.strides)}")
        order = st.levels if st.levels is not None else range(len(dense.strides))
        order = sorted(set(order), key=lambda lvl: -dense.strides[lvl])  # coarse to fine
        return [lm.Level(sel.features[lvl], sel.confidence[:, lvl], dense.features[lvl],
                         dense.confidences[lvl], dense.cameras[lvl]) for lvl in order]
