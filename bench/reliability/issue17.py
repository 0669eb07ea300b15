"""The runs of issue 17 (hostile and slow clients) on a real-size workload: 640x480 queries on
a map of 640x480 images, real engine, real uvicorn servers with their default settings.

- ``starvation``: a normal robot's latency alone, then with 8 stalled connections (1 kB of
  body, then nothing) and 8 clients sending 6000x6000 16-bit PNGs running;
- ``overload``: 32 and 64 SDK clients without retries; the server's own access log gives the
  refusal times (from the first middleware to the answer) and the admitted requests' times.
"""
from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np

from . import data, load, procs, slow

REAL_SIZE = {"num_points": 20000, "num_images": 16, "width": 640, "height": 480}
_ACCESS = re.compile(r"access: POST /v1/maps/\S+/localize (\d{3}) ([\d.]+)ms")


def loadavg() -> str:
    return Path("/proc/loadavg").read_text().split(" ", 3)[:3].__str__()


def real_size(tmp: Path) -> tuple[Path, bytes, dict]:
    """(archive, query PNG, camera) of the real-size toy map."""
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    archive = tmp / "archives-real" / "toy3.zip"
    if not archive.is_file():
        archive = data.make_archive(tmp / "archives-real", seed=3, **REAL_SIZE)
    im = make_toy_map(seed=3, **{**data.TOY, **REAL_SIZE}).images[1]
    return archive, im.data, im.camera.to_dict()


def _pct(values, q) -> float:
    return round(float(np.percentile(values, q)), 1) if values else float("nan")


def run_starvation(tmp: Path, requests: int = 40) -> dict:
    archive, image, camera = real_size(tmp)
    key = procs.KEYS["robot"]
    with procs.ServerProcess(tmp / "starve-store") as srv:
        map_id = load.upload_ready(srv.base_url, procs.KEYS["scout"], archive, timeout_s=600)
        slow.normal_robot(srv.base_url, key, map_id, image, camera, 3)  # warm
        la0 = loadavg()
        alone = slow.normal_robot(srv.base_url, key, map_id, image, camera, requests)
        big, big_camera = slow.huge_png()
        rss0 = procs.rss_bytes(srv.pid) / 2**20
        stalled = slow.StalledConnections(srv.base_url, key, map_id, image, camera, n=8)
        heavy = slow.HeavyClients(srv.base_url, key, map_id, big, big_camera, n=8)
        time.sleep(1.0)
        la1 = loadavg()
        loaded = slow.normal_robot(srv.base_url, key, map_id, image, camera, requests)
        rss1 = procs.rss_bytes(srv.pid) / 2**20
        heavy_out, stalled_out = heavy.close(), stalled.close()
    return {"requests": requests, "alone": alone, "loaded": loaded,
            "p95_ratio": round(loaded["p95_ms"] / alone["p95_ms"], 2),
            "p50_ratio": round(loaded["p50_ms"] / alone["p50_ms"], 2),
            "stalled": stalled_out, "heavy": heavy_out, "huge_png_bytes": len(big),
            "rss_mb_before_after": [round(rss0, 1), round(rss1, 1)],
            "loadavg_alone": la0, "loadavg_loaded": la1}


def run_overload(tmp: Path, clients: int, seconds: float) -> dict:
    archive, image, camera = real_size(tmp)
    with procs.ServerProcess(tmp / f"overload{clients}-store") as srv:
        map_id = load.upload_ready(srv.base_url, procs.KEYS["scout"], archive, timeout_s=600)
        load.run_clients(srv.base_url, procs.KEYS["robot"], map_id, image, camera,
                         clients=2, duration_s=2.0)  # warm: map loaded, pools started
        la = loadavg()
        stats = load.run_clients(srv.base_url, procs.KEYS["robot"], map_id, image, camera,
                                 clients=clients, duration_s=seconds, retries=0, timeout_s=60,
                                 server_pid=srv.pid)
        log = srv.log_text()
    times = {code: [float(ms) for c, ms in _ACCESS.findall(log) if c == code]
             for code in ("200", "503")}
    s = stats.summary()
    return {"clients": clients, "duration_s": s["duration_s"], "requests": s["requests"],
            "ok": s["ok"], "overloaded_503": s["overloaded_503"], "errors": s["errors"],
            "retry_after_s": s["retry_after_s"],
            "server_503_p50_ms": _pct(times["503"], 50),
            "server_503_p99_ms": _pct(times["503"], 99),
            "server_200_p50_ms": _pct(times["200"], 50),
            "server_200_p99_ms": _pct(times["200"], 99),
            "client_200_p50_ms": s["p50_ms"], "client_200_p99_ms": s["p99_ms"],
            "client_503_p50_ms": s["overload_p50_ms"], "client_503_p99_ms": s["overload_p99_ms"],
            "refusal_over_admitted_p99": round(_pct(times["503"], 99)
                                               / _pct(times["200"], 99), 3),
            "rss_start_max_mb": [s["rss_start_mb"], s["rss_max_mb"]], "loadavg": la}


def run_all(tmp: Path, quick: bool = False) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = {"cpus": os.cpu_count(), "workload": REAL_SIZE}
    out["starvation"] = run_starvation(tmp, 15 if quick else 40)
    for n in (32, 64):
        out[f"overload_{n}"] = run_overload(tmp, n, 8 if quick else 20)
    return out


def render_md(fig: dict) -> str:
    """The Markdown section of docs/RELIABILITY.md for these runs."""
    s = fig["starvation"]
    w = fig["workload"]
    md = [
        f"Written by `{fig['command']}` ({fig['cpus']} CPUs shared with other work: load "
        f"average {s['loadavg_alone']} at the start; {fig['elapsed_min']} min). Workload: "
        f"640x480 PNG queries on a map of {w['num_images']} images of {w['width']}x{w['height']}"
        f" and {w['num_points']} points (`make_toy_map`), real engine, one uvicorn process "
        "with the default settings. Timings on this shared machine are only comparable within "
        "one run: read the ratios.",
        "",
        "### Slow and heavy clients beside a normal robot",
        "",
        "8 connections that send the headers and 1 kB of a localize body, then nothing (a new "
        "one replaces each the server cuts), and 8 clients looping on a 6000x6000 16-bit PNG "
        f"({s['huge_png_bytes'] // 1000} kB, 216 MB decoded); one SDK robot localizing "
        f"{s['requests']} times in a row, alone and then with them.",
        "",
        "| robot | ok | failures | p50 | p95 | load average |",
        "|---|---|---|---|---|---|",
        f"| alone | {s['alone']['ok']} | {s['alone']['failures'] or 0} | {s['alone']['p50_ms']} ms "
        f"| {s['alone']['p95_ms']} ms | {s['loadavg_alone']} |",
        f"| with 8 stalled + 8 huge-image clients | {s['loaded']['ok']} | "
        f"{s['loaded']['failures'] or 0} | {s['loaded']['p50_ms']} ms | {s['loaded']['p95_ms']} "
        f"ms | {s['loadavg_loaded']} |",
        "",
        f"**p95 ratio loaded / alone: {s['p95_ratio']}** (p50: {s['p50_ratio']}). The stalled "
        f"connections got {s['stalled']['answers']} (408 = cut by the body timeout, 503 = "
        f"refused at the door), the huge images {s['heavy']['statuses']} (422 from the PNG "
        f"header, never decoded); server RSS {s['rss_mb_before_after'][0]} -> "
        f"{s['rss_mb_before_after'][1]} MB.",
        "",
        "### Overload: 32 and 64 clients, no retries",
        "",
        "| clients | requests | 200 | 503 | errors | server 503 p50 / p99 | server 200 p50 / p99 | "
        "client 200 p99 | refusal p99 / admitted p99 | load average |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n in (32, 64):
        o = fig[f"overload_{n}"]
        md.append(f"| {n} | {o['requests']} | {o['ok']} | {o['overloaded_503']} | "
                  f"{o['errors'] or 0} | {o['server_503_p50_ms']} / {o['server_503_p99_ms']} ms | "
                  f"{o['server_200_p50_ms']} / {o['server_200_p99_ms']} ms | "
                  f"{o['client_200_p99_ms']} ms | {o['refusal_over_admitted_p99']} | "
                  f"{o['loadavg']} |")
    md += ["", "Server times are the access log's (first middleware to the last byte of the "
           "answer); every 503 carried `Retry-After`.", "", EXPLAINED]
    return "\n".join(md) + "\n"


EXPLAINED = """How the robot keeps its latency beside the hostile clients: a stalled body is cut (408)
after `LOCALIZE_BODY_TIMEOUT_S` plus its size over `LOCALIZE_MIN_BODY_RATE` and holds no slot
meanwhile (slots are taken once the body is in); a 6000x6000 PNG is refused from its header
(`MAX_IMAGE_PIXELS` 4096 x 4096) and images within it are decoded within
`DECODE_MEMORY_BYTES`; a client past `TARPIT_AFTER` (20) invalid answers in ~10 s gets each
further one `TARPIT_DELAY_S` (1 s) late (`server/core/offenders.py`). Without the tarpit the
8 looping clients got ~180 refusals per second, and parsing their bodies on the event loop
took the interpreter from the engine's thread: on 2 idle cores the robot's p50 went 125 ->
447 ms and its p95 ratio was 4.2 (the stages in pure Python 8-9x slower, the network pass 2x),
although the two cores were not saturated (server 1.2 CPU-s/s).

How the admitted requests' latency is bounded: a request holds one of `MAX_INFLIGHT` (8)
slots only once its body is in, and 2 workers serve the slots, so an admitted request waits
behind at most 7 others and for at most `LOCALIZE_QUEUE_TIMEOUT_S` (10 s) before it gets 503
instead. The refusal itself happens in an ASGI middleware before authentication, body parsing
or any thread hop (`server/core/middleware.py`); its p99 is the event loop's wait for the CPU,
so it grows with the machine's load (118-159 ms at a load average of 22-24 on 2 cores in an
earlier run of this harness)."""
