"""In-process runs (no HTTP): the engine and the SIFT + PnP-RANSAC baseline on the same
decoded queries, one after the other, so both see the same machine load.

Sections 5 (side by side) and 6 (settings measured, profile) build on these.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from common import Stopwatch, accuracy, grouped_stages, percentiles, stage_percentiles

log = logging.getLogger(__name__)


def decoded(queries) -> list[tuple]:
    """(query, (H, W, 3) uint8 RGB) pairs, decoded before any clock starts."""
    return [(q, q.load_rgb()) for q in queries]


def _summary(records: list[dict]) -> dict:
    return {
        "latency_ms": percentiles([r["latency_ms"] for r in records]),
        "cpu_ms": percentiles([r["cpu_ms"] for r in records]),
        "accuracy": accuracy([r["error_t_m"] for r in records], [r["error_r_deg"] for r in records]),
    }


def run_engine(localizer, prepared, items, options: dict | None = None, warmup: int = 1,
               profiler=None, reference_pass: bool = False) -> dict:
    """``localizer.localize`` on each decoded query -> summary + per-query records.
    ``profiler`` (a ``cProfile.Profile``) is enabled around the timed calls only.

    ``reference_pass``: after each query, the shipped dense model's session on that query's
    image at its own size, twice, the second timed (``reference_cpu_ms`` per record, summary
    ``reference_cpu_ms``): #18's "one dense pass" measured in the same seconds as the query.
    The speed of these shared machines drifts by up to 1.4x within minutes (the same pass 85
    and 120 ms CPU, 2026-12-17), so a reference timed once at the end of a run moves the ratio
    by as much; the first of the two passes takes the cold caches (measured 1.03x the second)."""
    from cloudvision_vps.geometry import pose_errors
    from cloudvision_vps.server.engine.networks import _to_input

    for q, img in items[:warmup]:
        localizer.localize(prepared, img, q.camera, options=options)
    sw = Stopwatch()
    records = []
    for q, img in items:
        c0, t0 = time.process_time(), time.perf_counter()
        if profiler is not None:
            profiler.enable()
        res = localizer.localize(prepared, img, q.camera, options=options)
        if profiler is not None:
            profiler.disable()
        wall, cpu = 1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)
        et, er = pose_errors(res.T_map_cam if res.localized else None, q.T_map_cam)
        records.append({"name": q.name, "latency_ms": wall, "cpu_ms": cpu, "status": res.status,
                        "error_t_m": et, "error_r_deg": er, "timings_ms": dict(res.timings_ms),
                        "hypotheses": res.details.get("hypotheses"),
                        "cpu_stages_ms": dict(res.details.get("cpu_ms") or {}),
                        "lm_iterations": [it for _, it, _ in res.details.get("lm", [])]})
        if reference_pass:
            net = localizer.dense
            feed = {"image": _to_input(img)}
            net.session.run(net.output_names, feed)
            c0 = time.process_time()
            net.session.run(net.output_names, feed)
            records[-1]["reference_cpu_ms"] = 1e3 * (time.process_time() - c0)
    out = _summary(records)
    if reference_pass:
        out["reference_cpu_ms"] = percentiles([r["reference_cpu_ms"] for r in records])
    out["stages_ms"] = stage_percentiles(grouped_stages(r["timings_ms"]) for r in records)
    out["engine_stages_ms"] = stage_percentiles(r["timings_ms"] for r in records)
    out["engine_stages_cpu_ms"] = stage_percentiles(r["cpu_stages_ms"] for r in records)
    out["hypotheses_tried"] = percentiles([len(r["hypotheses"] or []) for r in records], (50, 95))
    return {**out, "queries": records, **sw.done()}


def prepare(localizer, map_data) -> tuple[object, dict]:
    """Engine ingest in process -> (PreparedMap, {seconds, s_per_image, cpu_s, cpu_s_per_image}).
    The per-map work (vocabulary, index) is inside: ``tuning`` or the ingest log splits it."""
    c0, t0 = time.process_time(), time.perf_counter()
    pm = localizer.prepare_map(map_data)
    s, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = max(map_data.num_images, 1)
    return pm, {"seconds": s, "s_per_image": s / n, "cpu_s": cpu, "cpu_s_per_image": cpu / n}


def run_sift(map_data, items, engine_options: dict | None = None, warmup: int = 1) -> dict:
    """The evaluation's SIFT + PnP-RANSAC row (``cloudvision_vps.evaluation``) with the engine's
    retrieval network, ingested here, then run on the same decoded queries."""
    from cloudvision_vps.evaluation.baselines.base import decode_image
    from cloudvision_vps.evaluation.baselines.retrieval import make_retriever
    from cloudvision_vps.evaluation.baselines.sift_pnp import SiftPnP
    from cloudvision_vps.geometry import pose_errors

    t0 = time.perf_counter()
    imgs = [decode_image(im.data, im.name) for im in map_data.images]
    retriever = make_retriever("engine", dict(engine_options or {})).fit(imgs)
    row = SiftPnP.from_map(map_data, retriever, images_rgb=imgs)
    ingest_s = time.perf_counter() - t0
    for q, img in items[:warmup]:
        row.localize(img, q.camera)
    sw = Stopwatch()
    records = []
    for q, img in items:
        c0, t1 = time.process_time(), time.perf_counter()
        T, info = row.localize(img, q.camera)
        wall, cpu = 1e3 * (time.perf_counter() - t1), 1e3 * (time.process_time() - c0)
        et, er = pose_errors(T, q.T_map_cam)
        records.append({"name": q.name, "latency_ms": wall, "cpu_ms": cpu, "error_t_m": et,
                        "error_r_deg": er, "timings_ms": info.get("timings_ms", {})})
    out = _summary(records)
    out["stages_ms"] = stage_percentiles(r["timings_ms"] for r in records)
    return {**out, "ingest_s": ingest_s, "ingest_s_per_image": ingest_s / max(len(imgs), 1),
            "queries": records, **sw.done()}


def dense_pass(localizer, items, repeats: int = 10) -> dict:
    """Wall and CPU ms of one pass of the engine's dense network on a query image (the first
    query), ``repeats`` times after a warm-up. ``wall_ms`` / ``cpu_ms``: the shipped model's
    session on the image at its own size (640 x 480 on the real sets), whatever the engine's
    ``dense_max_side``: the fixed reference of "engine CPU per query <= 1.5 x one dense pass
    at 640 x 480" (issue #18). ``engine_cpu_ms``: the engine's own pass (``localizer.dense``,
    resized to ``dense_max_side``), for comparison."""
    from cloudvision_vps.server.engine.networks import _to_input

    q, img = items[0]
    net = localizer.dense
    feed = {"image": _to_input(img)}

    def timed(fn):
        fn()
        wall, cpu = [], []
        for _ in range(repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            wall.append(1e3 * (time.perf_counter() - t0))
            cpu.append(1e3 * (time.process_time() - c0))
        return percentiles(wall), percentiles(cpu)

    wall, cpu = timed(lambda: net.session.run(net.output_names, feed))
    e_wall, e_cpu = timed(lambda: net(img, q.camera))
    return {"image_hw": list(img.shape[:2]), "wall_ms": wall, "cpu_ms": cpu,
            "engine_max_side": net.max_side, "engine_wall_ms": e_wall, "engine_cpu_ms": e_cpu}


def ratios(ours: dict, theirs: dict) -> dict:
    """ours / theirs: p50 and p95 latency (wall), p50 CPU, recall at (5 cm, 2 deg), median errors."""
    def div(a, b):
        return float(a) / float(b) if b and np.isfinite(a) and np.isfinite(b) else float("nan")

    a, b = ours["accuracy"], theirs["accuracy"]
    return {
        "latency_p50": div(ours["latency_ms"]["p50"], theirs["latency_ms"]["p50"]),
        "latency_p95": div(ours["latency_ms"]["p95"], theirs["latency_ms"]["p95"]),
        "cpu_p50": div(ours["cpu_ms"]["p50"], theirs["cpu_ms"]["p50"]),
        "recall_5cm_2deg": div(a["recall"]["5cm_2deg"], b["recall"]["5cm_2deg"]),
        "median_t": div(a["median_t_cm"], b["median_t_cm"]),
        "median_r": div(a["median_r_deg"], b["median_r_deg"]),
    }
