"""Section "workers": throughput of ``cloudvision serve --workers W`` with engine
``num_threads`` T, for several (W, T) on the same map (ingested once, in one store folder) in
the same run, with the load average before and after each configuration.

    python bench/perf/run.py --quick --sections workers [--workers-configs 1x2,1x1,2x1,2x2]
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common

from cloudvision_vps.localserver import free_port


def parse_configs(text: str) -> list[tuple[int, int]]:
    """``"1x2,2x1"`` -> [(workers, num_threads), ...]."""
    out = []
    for item in text.split(","):
        w, _, t = item.strip().partition("x")
        if not (w.isdigit() and t.isdigit()):
            raise SystemExit(f"--workers-configs {item!r}: expected WORKERSxTHREADS, e.g. 2x1")
        out.append((int(w), int(t)))
    return out


class WorkersServer:
    """``cloudvision serve --workers W`` on a free loopback port over ``store``."""

    def __init__(self, store: Path, workers: int, engine: dict, settings: dict, keys: dict):
        self.store, self.workers, self.keys = store, workers, keys
        port = free_port()
        self.url = f"http://127.0.0.1:{port}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("CLOUDVISION_")}
        env.update(CLOUDVISION_API_KEYS=json.dumps({v: k for k, v in keys.items()}),
                   CLOUDVISION_ENGINE=json.dumps(engine), OMP_NUM_THREADS="1")
        env.update({f"CLOUDVISION_{k.upper()}": str(v) for k, v in settings.items()})
        self.log_path = store.parent / f"{store.name}.w{workers}.log"
        with open(self.log_path, "ab") as logf:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "cloudvision_vps.cli.main", "serve", "--workers", str(workers),
                 "--host", "127.0.0.1", "--port", str(port), "--store", str(store)],
                env=env, stdout=logf, stderr=subprocess.STDOUT, start_new_session=True)
        self.worker_pids = self._wait_ready()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _wait_ready(self, timeout_s: float = 300.0) -> list[int]:
        import httpx

        seen: set[int] = set()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(seen) < self.workers:
            if self.proc.poll() is not None:
                raise RuntimeError(f"serve exited: {self.log_path.read_text()[-2000:]}")
            try:
                with httpx.Client(timeout=2.0) as c:  # a fresh connection: any worker
                    r = c.get(f"{self.url}/readyz")
                if r.status_code == 200:
                    seen.add(r.json()["pid"])
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        if len(seen) < self.workers:
            raise RuntimeError(f"only {len(seen)} of {self.workers} workers ready")
        return sorted(seen)

    def client(self, role: str = "robot", timeout: float = 120.0):
        from cloudvision_vps.client import Client

        return Client(self.url, self.keys[role], timeout=timeout, retries=0)

    def rss_mb(self) -> float:
        return sum(common.rss_mb(p) for p in self.worker_pids)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, 9)
                self.proc.wait(5)


def compare(dataset, configs: list[tuple[int, int]], clients: list[int], seconds: float,
            engine_options: dict, server_settings: dict, say) -> dict:
    import http_bench

    keys = {"admin": "bench-admin-" + secrets.token_hex(16),
            "robot": "bench-robot-" + secrets.token_hex(16)}
    store = Path(tempfile.mkdtemp(prefix="cv-bench-workers-"))
    out = {"dataset": dataset.name, "clients": clients, "seconds": seconds, "configs": []}
    map_id = None
    try:
        for workers, threads in configs:
            engine = {**engine_options, "num_threads": threads}
            say(f"[perf] workers={workers} num_threads={threads}: starting")
            srv = WorkersServer(store, workers, engine, server_settings, keys)
            try:
                if map_id is None:
                    with srv.client("admin") as admin:
                        job = admin.upload_map(dataset.map_dir, name=f"bench-{dataset.name}")
                        map_id = admin.wait_for_job(job, timeout=3600, poll=0.2).map_id
                http_bench.throughput(srv, map_id, dataset.queries, max(workers, 2), 2.0)  # warm
                row = {"workers": workers, "num_threads": threads, "pids": srv.worker_pids,
                       "loadavg_before": common.loadavg(), "runs": []}
                for n in clients:
                    say(f"[perf]   {n} clients, {seconds:g} s")
                    res = http_bench.throughput(srv, map_id, dataset.queries, n, seconds)
                    res["loadavg"] = common.loadavg()
                    res["server_rss_mb"] = srv.rss_mb()
                    row["runs"].append(res)
                row["loadavg_after"] = common.loadavg()
                out["configs"].append(row)
            finally:
                srv.close()
    finally:
        shutil.rmtree(store, ignore_errors=True)
    return out


def table(section: dict) -> str:
    """Markdown: one row per configuration, requests/s (p50 ms) per client count."""
    clients = section["clients"]
    head = "| workers x num_threads | " + " | ".join(f"{n} client(s)" for n in clients) + \
        " | load avg (before -> after) |"
    lines = [head, "|" + "---|" * (len(clients) + 2)]
    for row in section["configs"]:
        cells = [f"{r['requests_per_s']:.1f} req/s (p50 {r['latency_ms']['p50']:.0f} ms)"
                 if r.get("requests") else "–" for r in row["runs"]]
        lines.append(f"| {row['workers']} x {row['num_threads']} | " + " | ".join(cells) +
                     f" | {row['loadavg_before']:.1f} -> {row['loadavg_after']:.1f} |")
    return "\n".join(lines)
