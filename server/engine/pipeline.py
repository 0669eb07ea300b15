"""``Localizer``: the recipe. retrieve -> extract -> init -> (select points -> align) per
hypothesis -> verify. Hypotheses are made lazily and tried in turn until one is well
supported, so the common case pays for one PnP and one alignment.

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

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.mapstore.format.atomic import file_sha256

from . import bow, lm, retrieve, select
from .config import EngineConfig
from .factory import Stages, build_stages, keypoint_initializer
from .hypotheses import (PnPCandidate, cluster_poses, distinct_places, place_group, poses_agree,
                         spread_references)
from .ingest import prepare_map
from .init import QueryMatches
from .networks import DenseFeatureNet, GlobalDescriptorNet, check_image, resolve_model
from .prepared import MAP_ONLY, MUST_MATCH, PreparedMap, incompatibilities
from .results import LOCALIZED, NOT_LOCALIZED, LocalizationResult, Prior
from .verify import Hypothesis

log = logging.getLogger(__name__)

FIXED_KEYS = ("dense_features", "global_descriptor", "num_threads", "dense_max_side",
              "retrieval_max_side", "keypoints", "num_keypoints", "keypoint_max_side", "bow_size",
              "max_points_per_image",
              "index_type", "ivf_nlist", "pq_m")


class _Timer(dict):
    """Wall-clock milliseconds per stage (the dict) and process CPU milliseconds (``cpu``):
    on a busy machine the CPU time is what the stage would take with the cores to itself."""

    cpu: dict

    @contextmanager
    def __call__(self, name: str):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self[name] = self.get(name, 0.0) + 1e3 * (time.perf_counter() - t0)
            self.cpu[name] = self.cpu.get(name, 0.0) + 1e3 * (time.process_time() - c0)


def _pan_angles(max_deg: float, step_deg: float) -> list[float]:
    """0, then +-step, +-2 step, ... up to +-max_deg (degrees)."""
    k = int(max_deg // step_deg) if max_deg > 0 and step_deg > 0 else 0
    return [0.0] + [sgn * j * step_deg for j in range(1, k + 1) for sgn in (1, -1)]


def _panned(T_map_cam: Pose, yaw_deg: float) -> Pose:
    """``T_cam_map`` of a camera at ``T_map_cam`` turned by ``yaw_deg`` about its own y axis
    (image down: a pan for an upright camera)."""
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return (T_map_cam @ Pose(R, np.zeros(3))).inverse()


class Localizer:
    def __init__(self, config: EngineConfig, dense: DenseFeatureNet, global_net: GlobalDescriptorNet):
        self.config = config
        self.dense = dense
        self.global_net = global_net
        self.stages = build_stages(config)
        self._models = {"dense_features": dense.path.name,  # read once: the loaded sessions'
                        "dense_features_sha256": file_sha256(dense.path),  # files may change later
                        "global_descriptor": global_net.path.name,
                        "global_descriptor_sha256": file_sha256(global_net.path)}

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
        return prepare_map(map_data, self.dense, self.global_net, keypoint_initializer(c),
                           c.index_type, c.ivf_nlist, c.pq_m, c.max_points_per_image, c.seed,
                           progress, self.ingest_info(), c.bow_size)

    def ingest_info(self) -> dict:
        """What ``prepare_map`` records in ``PreparedMap.info``: the models (file name and
        SHA-256) and every ingest setting; ``check_compatible`` compares the ones of
        ``prepared.MUST_MATCH``."""
        c = self.config
        info = dict(self._models)
        info.update({k: getattr(c, k) for k in MUST_MATCH + MAP_ONLY if k not in info})
        return info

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
        self.check_compatible(prepared)
        timer = _Timer.fromkeys(("retrieve", "extract", "init", "select", "align", "verify"), 0.0)
        timer.cpu = dict.fromkeys(timer, 0.0)
        c_start = time.process_time()
        qm = QueryMatches(st.initializer, image_rgb, prepared.keypoints) if st.initializer else None
        if qm is not None and prior is None and st.bow_references and prepared.vocabulary is not None:
            with timer("init"):  # detected once: the bag of words, then the PnP
                qm.keypoints
        with timer("retrieve"):
            refs, deeper = self._references(prepared, image_rgb, prior, st, qm)
        names = [prepared.names[i] for i in refs]
        with timer("extract"):
            dense = self.dense(image_rgb, camera)
        hyps, results, supports, n_points, used = [], [], [], [], []
        scores: list[float] = []  # what the early stops read: the support, raised to the
        # acceptance level for a pose the keypoints back strongly (wide baselines, low support)
        for tier in self._hypotheses(prepared, qm, camera, refs, deeper, prior, st, timer,
                                     scores):
            with timer("select"):
                inputs = [self._select(prepared, dense, camera, h, refs, st) for h in tier]
            rough = tier[0].all_levels
            if len(tier) > 1:
                with timer("verify"):  # most supported first (before any LM); rough starts
                    pre = [st.verifier.prescore(sel.xyz, levels, st.lm_options, h.T_cam_map, rough)
                           for h, (sel, levels, _) in zip(tier, inputs)]  # on the coarsest level
                order = np.argsort(-np.asarray(pre), kind="stable")
                tier, inputs = [tier[i] for i in order], [inputs[i] for i in order]
            for k, (h, (sel, levels, h_refs)) in enumerate(zip(tier, inputs)):
                if len(hyps) >= st.max_hypotheses or (rough and k >= st.reference_tries):
                    break
                hyps.append(h)  # LM from each hypothesis, stopping early at a well-supported one
                with timer("align"):
                    lv = levels if h.all_levels else levels[-st.levels_from_pnp:]
                    res = lm.align(sel.xyz, lv, h.T_cam_map, st.lm_options,
                                   None if h.all_levels else self._anchors(qm, camera, h.T_cam_map, st))
                with timer("verify"):
                    sup = st.verifier.support(sel.xyz, levels[-1], st.lm_options, res)
                    scores.append(sup)
                    if st.early_accept_inliers and res.success and sup >= st.verifier.min_support \
                            and self._sparse_support(prepared, qm, camera, res, st) >= st.early_accept_inliers:
                        scores[-1] = max(sup, st.early_accept_support)
                results.append(res), supports.append(sup), n_points.append(len(sel))
                used.append([prepared.names[i] for i in h_refs])
                if max(scores) >= st.early_accept_support and k + 1 >= st.min_hypotheses:
                    break
            if len(hyps) >= st.max_hypotheses:
                break
        if not hyps:
            raise ValueError("map has no database images")
        if st.polish:
            self._polish(prepared, dense, camera, refs, st, timer, results, supports, used, qm)
        with timer("verify"):
            sparse = [self._sparse_support(prepared, qm, camera, r, st) for r in results]
        with timer("verify"):
            verdict = st.verifier(hyps, results, supports, sparse if qm is not None else None)
        timer["total"] = 1e3 * (time.perf_counter() - t_start)
        timer.cpu["total"] = 1e3 * (time.process_time() - c_start)
        details = {"cpu_ms": dict(timer.cpu), "hypotheses": [h.source for h in hyps], "supports": supports,
                   "support": verdict.support, "best": verdict.best, "sparse": sparse,
                   "verdict_features": verdict.features,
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

    def check_compatible(self, prepared: PreparedMap) -> None:
        """The map's cached features, FAISS index and keypoints only compare with the query's
        when both come from the same models at the same input sizes and the same keypoint
        detector (``prepared.MUST_MATCH``): ValueError naming every difference (a map
        prepared by a server with other models or sizes must be prepared again)."""
        bad = incompatibilities(prepared.info, self.ingest_info())
        if bad:
            raise ValueError("prepared map does not match this engine (prepared, engine): "
                             + ", ".join(f"{k} {a!r} vs {b!r}" for k, (a, b) in bad.items())
                             + "; prepare the map again")

    def _references(self, prepared: PreparedMap, image, prior: Prior | None, st: Stages,
                    qm: QueryMatches | None) -> tuple[list[int], Callable[[], list[int]]]:
        """(references, deeper ones on demand): near the prior, else the top
        ``num_references`` of the retrieval and, when asked for (a fallback when none of the
        top ones gives a supported pose), its next ranks up to ``deep_references``. With a
        bag of words in the map, the global descriptor's best ``bow_shortlist`` are re-ranked
        by the keypoints' words for the deeper ones (for the references too with
        ``bow_references``)."""
        if prior is not None:
            # a loose prior widens the search: 3 sigma, at least the configured radius
            ids = retrieve.references_near_prior(
                prepared.camera_centres, prior.T_map_cam, st.num_references,
                max(st.prior_max_distance_m, 3.0 * prior.sigma_t_m),
                min(max(st.prior_max_angle_deg, 3.0 * prior.sigma_r_deg), 180.0))
            if len(ids):
                return [int(i) for i in ids], list
            log.info("no database image near the prior: falling back to retrieval")
        ids, _ = retrieve.search(prepared.index, self.global_net(image),
                                 max(st.num_references, st.deep_references, st.bow_shortlist))
        if st.bow_references:
            ids = self._fused(prepared, qm, ids, st)
        refs = [int(i) for i in ids[: st.num_references]]

        def deeper() -> list[int]:
            ranked = ids if st.bow_references else self._fused(prepared, qm, ids, st)
            taken = set(refs)
            out = [int(i) for i in ranked[: max(st.num_references, st.deep_references)]
                   if int(i) not in taken]
            return out[: max(st.deep_references - st.num_references, 0)]

        return refs, deeper

    def _fused(self, prepared: PreparedMap, qm: QueryMatches | None, ids: np.ndarray,
               st: Stages) -> np.ndarray:
        """``ids`` (the global descriptor's order) with its best ``bow_shortlist`` re-ranked
        by reciprocal-rank fusion with the keypoints' bag of words (unchanged without one)."""
        if prepared.vocabulary is None or qm is None or st.bow_shortlist < 2:
            return ids
        desc = qm.keypoints[1]
        if not len(desc):
            return ids
        voc = prepared.vocabulary
        short = ids[: st.bow_shortlist]
        sim = prepared.bags.similarity(short, voc.bag(voc.assign(desc)), voc.size)
        return np.concatenate([bow.fuse_rankings(short, sim), ids[st.bow_shortlist:]])

    def _hypotheses(self, prepared: PreparedMap, qm: QueryMatches | None, camera: Camera, refs: list[int],
                    deeper: Callable[[], list[int]], prior: Prior | None, st: Stages, timer: "_Timer", supports: list[float]):
        """Initial poses in tiers, lazily: each tier is made only while the best support so
        far (``supports``: the caller's scores, support or the keypoint-backed level) asks for it. The prior; PnP against the
        retrieved references (keypoints detected once, agreeing poses merged); PnP against
        map images spread around them while the best support is below
        ``spread_below_support`` (aliasing: see ``hypotheses``); the best reference's own
        pose (or all of them when nothing else exists)."""
        def best() -> float:
            return max(supports, default=0.0)

        n = 0
        if prior is not None:
            n += 1
            yield [Hypothesis("prior", prior.T_map_cam.inverse(), all_levels=True)]
        if qm is not None and refs and best() < st.early_accept_support:
            tier: list[Hypothesis] = []
            confirmed = False  # a second reference's PnP agreed with an aligned hypothesis
            for i in refs:
                if best() >= st.early_accept_support and (confirmed or len(tier) >= st.min_hypotheses):
                    break
                with timer("init"):
                    new, agreeing = self._pnp(prepared, qm, camera, [[i]], tier, st)
                    confirmed = confirmed or agreeing > 0
                if new:
                    tier += new
                    n += 1
                    yield new
            if best() < st.early_accept_support and st.pnp_pool_size > 1:
                with timer("init"):  # wide baseline: matches of one place's images pooled
                    more, _ = self._pnp(prepared, qm, camera, self._groups(prepared, refs, st),
                                        tier, st)
                tier += more
                n += len(more)
                if more:
                    yield more
            if best() < st.early_accept_support or (
                    best() < st.spread_below_support and self._split(prepared, refs, st)):
                with timer("init"):
                    spread = spread_references(prepared.camera_centres, refs, st.pnp_spread_seeds,
                                               st.pnp_spread_m, st.prior_max_angle_deg,
                                               st.pnp_spread_step_m, st.pnp_spread_max)
                    more, _ = self._pnp(prepared, qm, camera, [[i] for i in spread], tier, st)
                tier += more
                n += len(more)
                if more:
                    yield more
            if best() < st.early_accept_support and st.pnp_pool_size > 1:
                with timer("retrieve"):
                    deep = deeper()
                with timer("init"):  # retrieval missed: places further down its ranking
                    more, _ = self._pnp(prepared, qm, camera,
                                        self._groups(prepared, deep, st, st.deep_places),
                                        tier, st) if deep else ([], 0)
                n += len(more)
                if more:
                    yield more
        if (st.use_reference_hypotheses or n == 0) and best() < st.early_accept_support:
            yield [Hypothesis(f"reference:{prepared.names[i]}:{yaw:+.0f}", _panned(prepared.T_map_cam[i], yaw),
                              all_levels=True) for i in refs[: 1 if n else st.max_hypotheses]
                   for yaw in _pan_angles(st.reference_pan_deg, st.reference_pan_step_deg)]

    def _split(self, prepared: PreparedMap, refs: list[int], st: Stages) -> bool:
        """Does the retrieval hesitate between places: are the best ``spread_check``
        references more than ``pnp_spread_m`` apart (always True when spread_check is 0)?"""
        if st.spread_check <= 0:
            return True
        top = refs[: st.spread_check]
        return len(distinct_places(prepared.camera_centres, top, st.pnp_spread_m, 2)) > 1

    def _anchors(self, qm: QueryMatches | None, camera: Camera, T_cam_map: Pose,
                 st: Stages) -> lm.Anchors | None:
        """The keypoint matches consistent with a (PnP) start, as sparse terms of its
        alignment; None when ``anchor_weight`` is 0 or too few are consistent."""
        if qm is None or st.anchor_weight <= 0:
            return None
        obj, img, _ = qm.consistent(camera, T_cam_map, st.anchor_threshold_px)
        if len(obj) < 6:
            return None
        return lm.Anchors(obj, img, camera, st.anchor_weight, st.anchor_scale_px)

    def _sparse_support(self, prepared: PreparedMap, qm: QueryMatches | None, camera: Camera,
                        res: lm.AlignResult, st: Stages) -> int:
        """Query keypoints consistent with an aligned pose: matched in any map image the
        query was matched with and reprojecting within the PnP threshold (0 without
        keypoints)."""
        if qm is None or not res.success:
            return 0
        return qm.inliers(camera, res.T_cam_map, st.initializer.threshold_px)

    def _groups(self, prepared: PreparedMap, ids: list[int], st: Stages,
                limit: int | None = None) -> list[list[int]]:
        """One group of map images per distinct place among ``ids`` (rank order): the
        images around its best-ranked member, for a pooled PnP."""
        db = prepared.camera_centres
        seeds = distinct_places(db, ids, st.pnp_pool_m, limit or st.pnp_pool_seeds)
        return [place_group(db, db.centres[s], db.axes[s], st.pnp_pool_m, st.pnp_pool_angle_deg,
                            st.pnp_pool_step_m, st.pnp_pool_size) for s in seeds]

    def _pnp(self, prepared: PreparedMap, qm: QueryMatches, camera: Camera,
             groups: list[list[int]], known: list[Hypothesis], st: Stages
             ) -> tuple[list[Hypothesis], int]:
        """PnP against each group of database images (a group of one: that image's matches;
        more: their matches pooled), agreeing poses merged; those agreeing with a ``known``
        hypothesis are counted, not returned -> (new hypotheses, most inliers first; number
        of poses that agreed with a known one)."""
        cands, size = [], {}
        for g in groups:
            pnp = qm.pnp(g, camera) if g else None
            if pnp is not None:
                cands.append(PnPCandidate(g[0], pnp.T_cam_map, pnp.num_inliers))
                size[g[0]] = len(g)
        out, agreeing = [], 0
        for c in cluster_poses(cands, st.pnp_agree_m, st.pnp_agree_deg):
            T = c.T_cam_map.inverse()
            if any(poses_agree(h.T_cam_map.inverse(), T, st.pnp_agree_m, st.pnp_agree_deg)
                   for h in known):
                agreeing += c.votes
                continue
            kind = "pnp" if size[c.reference] == 1 else f"pool{size[c.reference]}"
            out.append(Hypothesis(f"{kind}:{prepared.names[c.reference]}:{c.num_inliers}:{c.votes}",
                                  c.T_cam_map))
        return out, agreeing

    def _polish(self, prepared: PreparedMap, dense, camera: Camera, refs: list[int], st: Stages,
                timer: "_Timer", results: list, supports: list, used: list,
                qm: QueryMatches | None = None) -> None:
        """Align the best-supported result once more on the finest levels, with the points
        of the references nearest to the *aligned* pose (those nearest to a rough or aliased
        start can be a metre away); kept when its support is not lower (in place)."""
        ok = [i for i, r in enumerate(results) if r.success]
        if not ok:
            return
        b = max(ok, key=lambda i: (supports[i], -results[i].cost))
        h = Hypothesis("polish", results[b].T_cam_map)
        with timer("select"):
            sel, levels, h_refs = self._select(prepared, dense, camera, h, refs, st)
        if [prepared.names[i] for i in h_refs] == used[b]:
            return
        with timer("align"):
            res = lm.align(sel.xyz, levels[-st.levels_from_pnp:], h.T_cam_map, st.lm_options,
                           self._anchors(qm, camera, h.T_cam_map, st))
        with timer("verify"):
            sup = st.verifier.support(sel.xyz, levels[-1], st.lm_options, res)
        if res.success and sup >= supports[b]:
            results[b], supports[b], used[b] = res, sup, [prepared.names[i] for i in h_refs]

    def _select(self, prepared: PreparedMap, dense, camera: Camera, h: Hypothesis,
                retrieved: list[int], st: Stages):
        """Points and levels for one hypothesis: the references nearest to its pose (their
        features resemble the query's most), else the retrieved ones."""
        near = retrieve.references_near_prior(prepared.camera_centres, h.T_cam_map.inverse(),
                                              st.align_references, st.prior_max_distance_m,
                                              st.prior_max_angle_deg)
        refs = [int(i) for i in near] if len(near) else retrieved[: st.align_references]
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
