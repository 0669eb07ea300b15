"""Section 6: the profile and the settings measured.

``profile_engine``: cProfile over the engine's localize calls (in process, default settings)
-> the top functions by own time and the share of the big native calls (SIFT, ONNX,
matching, PnP, bilinear sampling).

``VARIANTS``: settings the engine already has (``EngineConfig`` keys), each measured on the
same decoded queries: latency, CPU time and accuracy. Keys fixed at ingest
(``pipeline.FIXED_KEYS``) get their own Localizer and prepared map; the others are passed
per query (``localize(options=...)``) on the default prepared map. (``early_accept_support=0.3``
and ``lm_max_iterations=10``, measured in ``results/table.md``, are constants since 2026-12-17:
``pipeline.SETTLE_SUPPORT``, ``lm.LMOptions``; no option reaches them.)
"""
from __future__ import annotations

import cProfile
import io
import logging
import pstats

from inproc import prepare, run_engine

log = logging.getLogger(__name__)

#: name -> EngineConfig overrides. "quick" marks the ones a --quick run measures.
VARIANTS: dict[str, dict] = {
    "default": {},
    "num_threads=1": {"num_threads": 1},
    "keypoint_max_side=240": {"keypoint_max_side": 240},
    "num_keypoints=500": {"num_keypoints": 500},
    "keypoints=orb": {"keypoints": "orb"},
    "dense_max_side=320": {"dense_max_side": 320},
    "max_hypotheses=2": {"max_hypotheses": 2},
    "max_points=512": {"max_points": 512},
    "num_references=2": {"num_references": 2},
    "fast A (combined)": {"num_threads": 1, "num_keypoints": 500, "max_points": 512,
                          "max_hypotheses": 2},
    "fast B (A + dense_max_side=320)": {"num_threads": 1, "num_keypoints": 500, "max_points": 512,
                                         "max_hypotheses": 2, "dense_max_side": 320},
}
QUICK_VARIANTS = ("default", "num_threads=1", "dense_max_side=320", "fast A (combined)")

#: Native calls whose own time is reported as a share of the profiled time.
HOTSPOTS = {
    "sift_detect": "detectAndCompute",
    "onnx_run": "onnxruntime",
    "bf_knn_match": "knnMatch",
    "pnp_ransac": "solvePnPRansac",
    "poselib_pnp": "estimate_absolute_pose",
    "bilinear_take": "method 'take'",
}


def _fixed_keys() -> set[str]:
    from cloudvision_vps.server.engine.pipeline import FIXED_KEYS

    return set(FIXED_KEYS)


def profile_engine(localizer, prepared, items, top: int = 25) -> dict:
    """cProfile of the timed localize calls -> {"text": top functions, "hotspots": shares}."""
    prof = cProfile.Profile()
    run = run_engine(localizer, prepared, items, profiler=prof)
    stats = pstats.Stats(prof)
    total = sum(v[2] for v in stats.stats.values())  # own time of every function
    shares = {}
    for key, needle in HOTSPOTS.items():
        own = sum(v[2] for (f, line, name), v in stats.stats.items() if needle in name or needle in f)
        shares[key] = {"s_per_query": own / max(len(items), 1), "share": own / total if total else 0.0}
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    buf2 = io.StringIO()
    pstats.Stats(prof, stream=buf2).sort_stats("cumulative").print_stats(top)
    return {"profiled_s": total, "queries": len(items), "hotspots": shares,
            "latency_ms": run["latency_ms"], "cpu_ms": run["cpu_ms"],
            "tottime": buf.getvalue(), "cumulative": buf2.getvalue()}


def measure_variants(map_data, items, names, base_localizer, base_prepared) -> dict:
    """Each named variant on the decoded ``items`` -> {name: summary without per-query rows}."""
    from cloudvision_vps.server.engine import Localizer

    fixed = _fixed_keys()
    out = {}
    for name in names:
        opts = VARIANTS[name]
        fixed_opts = {k: v for k, v in opts.items() if k in fixed}
        query_opts = {k: v for k, v in opts.items() if k not in fixed} or None
        ingest = None
        if not fixed_opts:
            loc, pm = base_localizer, base_prepared
        else:
            loc = Localizer.from_config(base_localizer.config.replace(**fixed_opts))
            ingest_keys = set(fixed_opts) - {"num_threads"}
            if ingest_keys:
                pm, ingest = prepare(loc, map_data)
            else:
                pm = base_prepared  # thread count does not change the prepared map
        log.info("variant %s", name)
        res = run_engine(loc, pm, items, options=query_opts)
        res.pop("queries")
        res["options"] = opts
        res["ingest"] = ingest
        out[name] = res
    return out
