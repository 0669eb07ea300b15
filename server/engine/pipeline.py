"""``Localizer``: the recipe. retrieve -> extract -> hypotheses -> align -> verify.

Starting poses come from the sources of ``hypotheses.sources`` (prior, PnP, reference poses),
made lazily and aligned in turn until the search is settled (one start well supported), so
the common case pays for one or two PnP and alignments. Each alignment is one ``Attempt``.

Images are arrays (decode-free): ``(H, W, 3) uint8`` RGB with a ``Camera``. ``options`` is a
mapping of EngineConfig keys (flat or sections, and ``preset``) overriding the engine's config
for one query (``FIXED_KEYS`` excepted: they are fixed when the engine or map is built).
"""
from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping

import numpy as np

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.mapstore.format.atomic import file_sha256

from . import hypotheses, ingest, lm, retrieve, select, verify
from .config import EngineConfig, flat_keys
from .factory import Stages, build_stages, keypoint_initializer
from .ingest import prepare_map
from .init import QueryMatches
from .networks import (DenseFeatureNet, GlobalDescriptorNet, check_image, limit_blas_threads,
                       resolve_model)
from .prepared import MAP_ONLY, MUST_MATCH, PreparedMap, incompatibilities
from .results import LOCALIZED, NOT_LOCALIZED, LocalizationResult, Prior
from .verify import MIN_SUPPORT, WEAK_SUPPORT, Verdict

log = logging.getLogger(__name__)

# the alignment from a PnP start (constants: no user would choose them)
LEVELS_FROM_PNP = 2          # finest levels aligned (the coarse ones are for rough starts)
ANCHOR_THRESHOLD_PX = 8.0    # keypoint matches within this of the start join as anchors ...
ANCHOR_SCALE_PX = 2.0        # ... each with a Cauchy loss of this scale
# the stop rule (``_Search.settled``): an attempt settles the search with this support ...
SETTLE_SUPPORT = 0.5
SETTLE_INLIERS = 40          # ... or with verify.MIN_SUPPORT and this many keypoint inliers
#: ... or with this many keypoint inliers at support >= verify.WEAK_SUPPORT: on tum-fr1-rpy
#: the alignments per query fall from 4.3 to 2.3 for the same poses within noise; the aliased
#: corridor poses of the synthetic office that the keypoints back have <= 86 (bench/README.md,
#: "Verdict")
KEYPOINT_SETTLE_INLIERS = 100
#: Once settled, a further start (the second of ``hypotheses.MIN_HYPOTHESES``, a rival) is
#: aligned only if its pre-score (``Verifier.prescore``: support of the unrefined start, one
#: level coarser) reaches this share of the best support so far (the verdict ranks by
#: support): on small, office, office off-path, office-moving, office seed 1 and tum-fr1-rpy
#: the 11-84 % below it never reached the best support after alignment; the lowest share of
#: one that did was 0.25, a tum-fr1-rpy start (server/engine/README.md, "Aliases")
SETTLED_PRESCORE = 0.2
# the references and points of one alignment
#: its points come from the database images nearest its start (3: tum-fr1-rpy 84.5 -> 90.5 % at
#: (5 cm, 2 deg) with the multi-view reference features; the corridor alias it let through is
#: the verdict's ambiguity test's, server/engine/README.md "Ambiguity") ...
ALIGN_REFERENCES = 3
PRIOR_RADIUS_M = 5.0         # ... within this distance and
PRIOR_ANGLE_DEG = 60.0       # ... viewing-direction angle (with a prior: its 3 sigma if wider)
SEED = 0                     # the points' subsampling (seeded: the same pose whatever ran before)

FIXED_KEYS = ("dense_features", "global_descriptor", "num_threads", "dense_max_side",
              "retrieval_max_side", "keypoints", "num_keypoints", "keypoint_max_side",
              "index_type")


class _Timer(dict):
    """Wall-clock milliseconds per stage (the dict) and process CPU milliseconds (``cpu``):
    on a busy machine the CPU time is what the stage would take with the cores to itself."""

    cpu: dict

    @classmethod
    def start(cls) -> "_Timer":
        timer = cls.fromkeys(("retrieve", "extract", "init", "select", "align", "verify"), 0.0)
        timer.cpu = dict.fromkeys(timer, 0.0)
        timer._t0, timer._c0 = time.perf_counter(), time.process_time()
        return timer

    def stop(self) -> dict:
        """Sets the totals -> ``{"cpu_ms": ...}`` for the details."""
        self["total"] = 1e3 * (time.perf_counter() - self._t0)
        self.cpu["total"] = 1e3 * (time.process_time() - self._c0)
        return {"cpu_ms": dict(self.cpu)}

    def elapsed_ms(self) -> float:
        return 1e3 * (time.perf_counter() - self._t0)

    @contextmanager
    def __call__(self, name: str):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self[name] = self.get(name, 0.0) + 1e3 * (time.perf_counter() - t0)
            self.cpu[name] = self.cpu.get(name, 0.0) + 1e3 * (time.process_time() - c0)


@dataclass(frozen=True)
class _Query:
    """What every step of one query reads."""

    prepared: PreparedMap
    camera: Camera
    dense: Any                 # the query's DenseFeatures
    qm: QueryMatches | None    # its keypoints and matches (None: no keypoints)
    refs: list[int]            # retrieved database images, best first
    st: Stages
    timer: _Timer


@dataclass(frozen=True)
class Attempt:
    """One alignment: its start, the points selected for it (``points``: their number), the
    database images they came from (``references``: names), the LM result, its dense
    ``support``, its ``score`` (the support, raised to ``SETTLE_SUPPORT`` when the
    keypoints back it: ``SETTLE_INLIERS``) and its keypoint inliers (set for every
    attempt after the search, on the matches of the whole query)."""

    start: hypotheses.Start
    points: int
    references: list[str]
    result: lm.AlignResult
    support: float
    score: float
    keypoint_inliers: int = 0


class _Search:
    """The attempts so far and the one stop rule: ``settled`` once an attempt's score
    reaches ``SETTLE_SUPPORT``; ``full`` at ``max_hypotheses`` attempts, or once the
    query has run ``deadline_ms`` (``late``)."""

    def __init__(self, st: Stages, timer: "_Timer"):
        self.st = st
        self.timer = timer
        self.attempts: list[Attempt] = []
        self.skipped: list[str] = []   # starts pre-scored out once settled (their sources)
        self.late = False

    @property
    def best(self) -> float:
        return max((a.score for a in self.attempts), default=0.0)

    @property
    def best_support(self) -> float:
        return max((a.support for a in self.attempts), default=0.0)

    @property
    def settled(self) -> bool:
        return self.best >= SETTLE_SUPPORT

    @property
    def tried(self) -> int:
        return len(self.attempts)

    @property
    def full(self) -> bool:
        deadline = self.st.hypotheses.deadline_ms
        if deadline is not None and self.timer.elapsed_ms() >= deadline:
            self.late = True
        return self.late or len(self.attempts) >= self.st.hypotheses.max_hypotheses


def _not_localized(why: str, confidence: float, references: list[str], num_points: int,
                   timer: _Timer, details: dict) -> LocalizationResult:
    """No pose, with the reason, the confidence it would have had and what was tried."""
    return LocalizationResult(NOT_LOCALIZED, None, None, confidence, references, num_points,
                              dict(timer), why, details)


def _details(attempts: list[Attempt], verdict: Verdict) -> dict:
    return {"hypotheses": [a.start.source for a in attempts],
            "supports": [a.support for a in attempts], "support": verdict.support,
            "best": verdict.best, "sparse": [a.keypoint_inliers for a in attempts],
            "verdict_features": verdict.features,
            "lm": [(a.result.status, a.result.iterations, a.result.cost) for a in attempts]}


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
        """Load the ONNX sessions named by the config (registry names or .onnx paths), with
        ``num_threads`` onnxruntime threads each; numpy's BLAS goes to one thread for the
        process (``networks.limit_blas_threads``: it only spins on the engine's products)."""
        if not isinstance(config, EngineConfig):
            config = EngineConfig.from_dict(config)
        limit_blas_threads()
        m = config.models
        dense = DenseFeatureNet(resolve_model(m.dense_features, "dense_features"),
                                m.num_threads, m.dense_max_side)
        glob = GlobalDescriptorNet(resolve_model(m.global_descriptor, "global_descriptor"),
                                   m.num_threads, m.retrieval_max_side)
        return cls(config, dense, glob)

    # ------------------------------------------------------------------ ingest
    def prepare_map(self, map_data, progress: Callable[[int, int], None] | None = None) -> PreparedMap:
        c = self.config
        return prepare_map(map_data, self.dense, self.global_net, keypoint_initializer(c),
                           c.retrieval.index_type, progress=progress, info=self.ingest_info())

    def ingest_info(self) -> dict:
        """What ``prepare_map`` records in ``PreparedMap.info``: the models (file name and
        SHA-256) and every ingest setting; ``check_compatible`` compares the ones of
        ``prepared.MUST_MATCH``."""
        info = dict(self._models)
        values = self.config.to_dict() | ingest.RECORDED  # keys, and the ingest's constants
        info.update({k: values[k] for k in MUST_MATCH + MAP_ONLY if k not in info})
        return info

    # ------------------------------------------------------------------ query
    def localize(self, prepared: PreparedMap, image_rgb: np.ndarray, camera: Camera,
                 prior: Prior | None = None, options: Mapping[str, Any] | None = None
                 ) -> LocalizationResult:
        """One query: retrieve -> extract -> hypotheses -> align -> verify. Bad input
        (image, camera, options, a map prepared for another engine) raises ValueError; a
        pose the evidence does not support is ``not_localized`` with the reason."""
        check_image(image_rgb, "image_rgb")
        if (image_rgb.shape[1], image_rgb.shape[0]) != (camera.width, camera.height):
            raise ValueError(f"image_rgb is {image_rgb.shape[1]}x{image_rgb.shape[0]}, "
                             f"camera is {camera.width}x{camera.height}")
        st = self._stages(options)
        self.check_compatible(prepared)
        timer = _Timer.start()
        qm = QueryMatches(st.initializer, image_rgb, prepared.keypoints) if st.initializer else None
        # 1. retrieve: the references near the prior, else the retrieval's best
        with timer("retrieve"):
            refs, deeper = self._references(prepared, image_rgb, prior, st)
        if qm is not None:  # PnP visits every retrieved reference: matched in one go
            qm.expect(refs)
        # 2. extract: the query's dense features (the references' are cached in the map)
        with timer("extract"):
            dense = self.dense(image_rgb, camera)
        q = _Query(prepared, camera, dense, qm, refs, st, timer)
        # 3. hypotheses -> 4. align, source after source until the search is settled
        search = self._search(q, hypotheses.sources(prepared, qm, camera, refs, deeper, prior,
                                                    st, timer))
        attempts = search.attempts
        if not attempts and search.late:
            details = timer.stop() | {"deadline_reached": True}
            return _not_localized(f"deadline of {st.hypotheses.deadline_ms:g} ms reached before "
                                  "any alignment", 0.0, [prepared.names[i] for i in refs], 0,
                                  timer, details)
        if not attempts:  # no prior and no reference to start from
            raise ValueError("map has no database images")
        with timer("verify"):  # the same keypoint evidence for every pose
            attempts = [replace(a, keypoint_inliers=self._keypoint_inliers(q, a.result))
                        for a in attempts]
        # 5. verify
        with timer("verify"):
            verdict = st.verifier([a.start for a in attempts], [a.result for a in attempts],
                                  [a.support for a in attempts],
                                  [a.keypoint_inliers for a in attempts] if qm is not None else None)
        details = timer.stop() | _details(attempts, verdict) | {"deadline_reached": search.late,
                                                                 "skipped": search.skipped}
        if not verdict.localized:
            return _not_localized(verdict.message, verdict.confidence,
                                  [prepared.names[i] for i in refs],
                                  max(a.points for a in attempts), timer, details)
        best = attempts[verdict.best]
        covariance = verify.with_map_pose_noise(verdict.covariance, prepared.info.get("pose_noise"),
                                                verdict.T_map_cam)
        return LocalizationResult(LOCALIZED, verdict.T_map_cam, covariance, verdict.confidence,
                                  best.references, best.result.num_points, dict(timer),
                                  verdict.message, details, verdict.T_map_cam_rival)

    # ------------------------------------------------------------------ steps
    def _stages(self, options: Mapping[str, Any] | None) -> Stages:
        if not options:
            return self.stages
        fixed = sorted(set(flat_keys(options)) & set(FIXED_KEYS))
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

    def _references(self, prepared: PreparedMap, image, prior: Prior | None, st: Stages
                    ) -> tuple[list[int], Callable[[], list[int]]]:
        """(references, deeper ones on demand): near the prior, else the top
        ``num_references`` of the retrieval and, when asked for (a fallback when none of the
        top ones gives a supported pose), its next ranks up to ``deep_references``."""
        if prior is not None:
            # a loose prior widens the search: 3 sigma, at least the configured radius
            ids = retrieve.references_near_prior(
                prepared.camera_centres, prior.T_map_cam, st.retrieval.num_references,
                max(PRIOR_RADIUS_M, 3.0 * prior.sigma_t_m),
                min(max(PRIOR_ANGLE_DEG, 3.0 * prior.sigma_r_deg), 180.0))
            if len(ids):
                return [int(i) for i in ids], list
            log.info("no database image near the prior: falling back to retrieval")
        ids, _ = retrieve.search(prepared.index, self.global_net(image),
                                 max(st.retrieval.num_references, st.hypotheses.deep_references))
        refs = [int(i) for i in ids[: st.retrieval.num_references]]

        def deeper() -> list[int]:
            taken = set(refs)
            out = [int(i) for i in ids[: max(st.retrieval.num_references,
                                             st.hypotheses.deep_references)]
                   if int(i) not in taken]
            return out[: max(st.hypotheses.deep_references - st.retrieval.num_references, 0)]

        return refs, deeper

    def _search(self, q: "_Query", sources: list[hypotheses.Source]) -> "_Search":
        """Try the starts of each source in turn while it is wanted (``Source.wanted``: the
        one stop rule, ``_Search.settled``, and the source's own condition), at most
        ``max_hypotheses`` of them and none after ``deadline_ms`` -> one ``Attempt`` per
        alignment."""
        search = _Search(q.st, q.timer)
        for source in sources:
            batches = source.batches()
            while not search.full and source.wanted(search):
                batch = next(batches, None)
                if batch is None:
                    break
                batch = source.admit(batch, search)
                if batch:
                    self._try(q, batch, search)
        return search

    def _try(self, q: "_Query", batch: list[hypotheses.Start], search: "_Search") -> None:
        """Align the starts of one batch, most supported first (pre-scored before any LM when
        there are several; a rough batch: at most ``reference_tries`` of it), stopping when
        the search is settled and ``min_hypotheses`` of the batch were considered; once
        settled, a start whose pre-score is below ``SETTLED_PRESCORE`` x the best support is
        not aligned (``_Search.skipped``)."""
        st, timer = q.st, q.timer
        with timer("select"):
            inputs = [self._select(q, s.T_cam_map) for s in batch]
        rough = batch[0].all_levels
        pre: list[float | None] = [None] * len(batch)
        if len(batch) > 1:
            with timer("verify"):  # rough starts on the coarsest level
                pre = [st.verifier.prescore(sel.xyz, levels, st.lm_options, s.T_cam_map, rough)
                       for s, (sel, levels, _) in zip(batch, inputs)]
            order = np.argsort(-np.asarray(pre), kind="stable")
            batch, inputs, pre = ([x[i] for i in order] for x in (batch, inputs, pre))
        for k, (start, (sel, levels, refs)) in enumerate(zip(batch, inputs)):
            if search.full or (rough and k >= hypotheses.REFERENCE_TRIES):
                return
            if search.settled:  # a check of the settled pose: aligned if it could compete
                if pre[k] is None:
                    with timer("verify"):
                        pre[k] = st.verifier.prescore(sel.xyz, levels, st.lm_options,
                                                      start.T_cam_map, rough)
                if pre[k] < SETTLED_PRESCORE * search.best_support:
                    search.skipped.append(start.source)
                    continue
            search.attempts.append(self._align(q, start, sel, levels, refs))
            if search.settled and k + 1 >= hypotheses.MIN_HYPOTHESES:
                return

    def _align(self, q: "_Query", start: hypotheses.Start, sel: select.Selection,
               levels: list[lm.Level], refs: list[int]) -> "Attempt":
        """LM from one start (every level from a rough start; the finest ``levels_from_pnp``
        with keypoint anchors from a PnP one), its support and its score."""
        st = q.st
        with q.timer("align"):
            lv = levels if start.all_levels else levels[-LEVELS_FROM_PNP:]
            res = lm.align(sel.xyz, lv, start.T_cam_map, st.lm_options,
                           None if start.all_levels else self._anchors(q, start.T_cam_map))
        with q.timer("verify"):
            sup = st.verifier.support(sel.xyz, levels[-1], st.lm_options, res)
            score = sup
            if res.success and sup >= WEAK_SUPPORT:
                kp = self._keypoint_inliers(q, res)
                if kp >= KEYPOINT_SETTLE_INLIERS or (sup >= MIN_SUPPORT and kp >= SETTLE_INLIERS):
                    score = max(sup, SETTLE_SUPPORT)
        return Attempt(start, len(sel), [q.prepared.names[i] for i in refs], res, sup, score)

    def _anchors(self, q: "_Query", T_cam_map: Pose) -> lm.Anchors | None:
        """The keypoint matches consistent with a (PnP) start, as sparse terms of its
        alignment; None when ``anchor_weight`` is 0 or too few are consistent."""
        st = q.st
        if q.qm is None or st.alignment.anchor_weight <= 0:
            return None
        obj, img, _ = q.qm.consistent(q.camera, T_cam_map, ANCHOR_THRESHOLD_PX)
        if len(obj) < 6:
            return None
        return lm.Anchors(obj, img, q.camera, st.alignment.anchor_weight, ANCHOR_SCALE_PX)

    def _keypoint_inliers(self, q: "_Query", res: lm.AlignResult) -> int:
        """Query keypoints consistent with an aligned pose: matched in any map image the
        query was matched with and reprojecting within the PnP threshold (0 without
        keypoints)."""
        if q.qm is None or not res.success:
            return 0
        return q.qm.inliers(q.camera, res.T_cam_map, q.st.initializer.threshold_px)

    def _select(self, q: "_Query", T_cam_map: Pose):
        """Points and levels for one start: the references nearest to its pose (their
        features resemble the query's most), else the retrieved ones."""
        st, prepared = q.st, q.prepared
        near = retrieve.references_near_prior(prepared.camera_centres, T_cam_map.inverse(),
                                              ALIGN_REFERENCES, PRIOR_RADIUS_M,
                                              PRIOR_ANGLE_DEG)
        refs = [int(i) for i in near] if len(near) else q.refs[:ALIGN_REFERENCES]
        sel = select.gather(prepared, refs)
        sel = select.select_for_query(sel, q.camera, T_cam_map, st.alignment.max_points,
                                      np.random.default_rng(SEED))
        return sel, self._levels(sel, q.dense, prepared), refs

    def _levels(self, sel: select.Selection, dense, prepared: PreparedMap) -> list[lm.Level]:
        """Every feature level, coarse to fine."""
        if tuple(dense.strides) != tuple(prepared.strides):
            raise ValueError(f"map was prepared with strides {list(prepared.strides)}, "
                             f"the dense model has {list(dense.strides)}")
        order = sorted(range(len(dense.strides)), key=lambda lvl: -dense.strides[lvl])  # coarse to fine
        return [lm.Level(sel.features[lvl], sel.confidence[:, lvl], dense.features[lvl],
                         dense.confidences[lvl], dense.cameras[lvl]) for lvl in order]
