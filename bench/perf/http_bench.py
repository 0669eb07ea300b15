"""Sections 1, 2 and 4 over real HTTP: latency (one client), throughput (N concurrent
clients) and ingest (upload to job success), all through the SDK against a loopback server.

Query images are sent as recorded (their PNG/JPEG bytes, read before the clock starts).
"""
from __future__ import annotations

import logging
import threading
import time

import numpy as np

from common import Stopwatch, accuracy, grouped_stages, percentiles, rss_mb, stage_percentiles

log = logging.getLogger(__name__)


def _payloads(queries) -> list[tuple]:
    return [(q.name, q.image_path.read_bytes(), q.camera, q.T_map_cam) for q in queries]


def ingest(server, dataset) -> dict:
    """Section 4: upload + ingest of the dataset's map through the server."""
    sw = Stopwatch()
    rss0 = rss_mb(server.pid)
    map_id, seconds = server.upload(dataset.map_dir, name=f"bench-{dataset.name}")
    n = dataset.num_db_images
    return {"map_id": map_id, "num_images": n, "seconds": seconds,
            "s_per_image": seconds / max(n, 1), "server_rss_mb_before": rss0,
            "server_rss_mb_after": rss_mb(server.pid), **sw.done()}


def latency(server, map_id: str, queries, warmup: int = 2) -> dict:
    """Section 1: sequential localize requests from one client; client round trip, server
    stages and accuracy per query."""
    from cloudvision_vps.geometry import pose_errors

    payloads = _payloads(queries)
    per_query = []
    with server.client() as c:
        for name, data, cam, _ in payloads[:warmup]:
            c.localize(map_id, data, cam)
        sw = Stopwatch()
        for name, data, cam, truth in payloads:
            t0 = time.perf_counter()
            r = c.localize(map_id, data, cam)
            rt = 1e3 * (time.perf_counter() - t0)
            et, er = pose_errors(r.T_map_cam if r.localized else None, truth)
            per_query.append({"name": name, "round_trip_ms": rt, "status": r.status,
                              "error_t_m": et, "error_r_deg": er,
                              "timings_ms": dict(r.timings_ms)})
    stages = [grouped_stages(q["timings_ms"]) for q in per_query]
    return {
        "round_trip_ms": percentiles([q["round_trip_ms"] for q in per_query]),
        "server_total_ms": percentiles([q["timings_ms"].get("total", np.nan) for q in per_query]),
        "stages_ms": stage_percentiles(stages),
        "engine_stages_ms": stage_percentiles(q["timings_ms"] for q in per_query),
        "accuracy": accuracy([q["error_t_m"] for q in per_query], [q["error_r_deg"] for q in per_query]),
        "server_rss_mb": rss_mb(server.pid),
        "queries": per_query, **sw.done(),
    }


def throughput(server, map_id: str, queries, clients: int, duration_s: float,
               min_requests: int = 2) -> dict:
    """Section 2: ``clients`` threads, each with its own SDK client, cycling through the
    queries for ``duration_s`` (and at least ``min_requests`` each); -> requests/s."""
    from cloudvision_vps.client import CloudVisionError

    payloads = _payloads(queries)
    lat, errors, lock = [], {}, threading.Lock()
    start = threading.Barrier(clients + 1)

    def worker(k: int) -> None:
        with server.client() as c:
            start.wait()
            i, done = k, 0
            while done < min_requests or time.perf_counter() < t_end:
                _, data, cam, _ = payloads[i % len(payloads)]
                t0 = time.perf_counter()
                try:
                    c.localize(map_id, data, cam)
                    ok = True
                except CloudVisionError as exc:
                    ok = False
                    with lock:
                        errors[type(exc).__name__] = errors.get(type(exc).__name__, 0) + 1
                dt = 1e3 * (time.perf_counter() - t0)
                with lock:
                    if ok:
                        lat.append(dt)
                i, done = i + clients, done + 1

    threads = [threading.Thread(target=worker, args=(k,), daemon=True) for k in range(clients)]
    for t in threads:
        t.start()
    sw = Stopwatch()
    t_end = time.perf_counter() + duration_s
    start.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return {"clients": clients, "requests": len(lat), "errors": errors, "wall_s": wall,
            "requests_per_s": len(lat) / wall if wall > 0 else float("nan"),
            "latency_ms": percentiles(lat), "server_rss_mb": rss_mb(server.pid),
            **{k: v for k, v in sw.done().items() if k != "wall_s"}}


def overhead(server, map_id: str, queries, repeats: int = 3) -> dict:
    """Everything but the engine: against a ``BenchServer(memo=True)`` (repeated images are
    answered from a cache), after one pass that fills the cache. Through the SDK and as a
    bare ``httpx`` multipart post, to tell SDK cost from server cost."""
    import json

    import httpx

    payloads = _payloads(queries)
    with server.client() as c:
        for _, data, cam, _ in payloads:  # fill the cache (runs the engine once per image)
            c.localize(map_id, data, cam)
        sw = Stopwatch()
        sdk, server_ms = [], []
        for _ in range(repeats):
            for _, data, cam, _ in payloads:
                t0 = time.perf_counter()
                r = c.localize(map_id, data, cam)
                sdk.append(1e3 * (time.perf_counter() - t0))
                server_ms.append(r.timings_ms.get("total", np.nan))
    raw = []
    headers = {"Authorization": f"Bearer {server.keys['robot']}"}
    with httpx.Client(base_url=server.url, headers=headers, timeout=120) as h:
        for _ in range(repeats):
            for name, data, cam, _ in payloads:
                req = json.dumps({"camera": cam.to_dict()})
                t0 = time.perf_counter()
                resp = h.post(f"/v1/maps/{map_id}/localize", files={"image": (name, data, "image/png")},
                              data={"request": req})
                resp.raise_for_status()
                resp.json()
                raw.append(1e3 * (time.perf_counter() - t0))
    return {"sdk_round_trip_ms": percentiles(sdk), "raw_httpx_round_trip_ms": percentiles(raw),
            "server_total_ms": percentiles(server_ms),
            "image_kb": float(np.mean([len(p[1]) for p in payloads]) / 1024), **sw.done()}
