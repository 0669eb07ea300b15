"""Concurrent SDK clients against a running server: the load and overload figures.

Each client is one ``cloudvision_vps.client.Client`` in its own thread, localizing the same
query in a loop for ``duration_s``; a sampler thread reads the server's RSS from /proc.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class LoadStats:
    clients: int
    duration_s: float
    ok: int = 0
    localized: int = 0
    overloaded: int = 0
    errors: dict = field(default_factory=dict)  # exception type name -> count
    latencies_ms: list = field(default_factory=list)  # answered 200
    overload_ms: list = field(default_factory=list)  # answered 503 overloaded
    retry_after: set = field(default_factory=set)
    rss_mb: list = field(default_factory=list)

    @property
    def requests(self) -> int:
        return self.ok + self.overloaded + sum(self.errors.values())

    @property
    def num_errors(self) -> int:
        return sum(self.errors.values())

    def pct(self, values: list, q: float) -> float:
        return float(np.percentile(values, q)) if values else float("nan")

    def summary(self) -> dict:
        rss = self.rss_mb or [float("nan")]
        return {
            "clients": self.clients, "duration_s": round(self.duration_s, 1),
            "requests": self.requests, "ok": self.ok, "localized": self.localized,
            "overloaded_503": self.overloaded, "errors": dict(self.errors),
            "throughput_rps": round(self.requests / self.duration_s, 1),
            "p50_ms": round(self.pct(self.latencies_ms, 50), 1),
            "p99_ms": round(self.pct(self.latencies_ms, 99), 1),
            "max_ms": round(max(self.latencies_ms, default=float("nan")), 1),
            "overload_p50_ms": round(self.pct(self.overload_ms, 50), 1),
            "overload_p99_ms": round(self.pct(self.overload_ms, 99), 1),
            "overload_max_ms": round(max(self.overload_ms, default=float("nan")), 1),
            "retry_after_s": sorted(self.retry_after),
            "rss_start_mb": round(rss[0], 1), "rss_max_mb": round(max(rss), 1),
            "rss_end_mb": round(rss[-1], 1),
        }


def run_clients(base_url: str, api_key: str, map_id: str, image: bytes, camera: dict, *,
                clients: int = 8, duration_s: float = 5.0, retries: int = 3,
                timeout_s: float = 30.0, server_pid: int | None = None,
                pause_s: float = 0.0) -> LoadStats:
    """``clients`` SDK clients localizing ``image`` for ``duration_s`` seconds."""
    from cloudvision_vps.client import Client, OverloadedError

    from .procs import rss_bytes

    stats = LoadStats(clients=clients, duration_s=duration_s)
    lock = threading.Lock()
    stop = threading.Event()
    start = threading.Barrier(clients + 1)

    def worker() -> None:
        with Client(base_url, api_key=api_key, timeout=timeout_s, retries=retries) as cv:
            start.wait()
            while not stop.is_set():
                t0 = time.perf_counter()
                try:
                    result = cv.localize(map_id, image, camera)
                except OverloadedError as exc:
                    dt = 1e3 * (time.perf_counter() - t0)
                    with lock:
                        stats.overloaded += 1
                        stats.overload_ms.append(dt)
                        stats.retry_after.add(exc.retry_after)
                except Exception as exc:  # noqa: BLE001 - every failure is a figure
                    with lock:
                        name = type(exc).__name__
                        stats.errors[name] = stats.errors.get(name, 0) + 1
                else:
                    dt = 1e3 * (time.perf_counter() - t0)
                    with lock:
                        stats.ok += 1
                        stats.localized += bool(result.localized)
                        stats.latencies_ms.append(dt)
                if pause_s:
                    time.sleep(pause_s)

    def sampler() -> None:
        while not stop.is_set():
            try:
                stats.rss_mb.append(rss_bytes(server_pid) / 2**20)
            except (OSError, RuntimeError):
                return
            stop.wait(0.1)

    threads = [threading.Thread(target=worker, daemon=True) for _ in range(clients)]
    if server_pid is not None:
        threads.append(threading.Thread(target=sampler, daemon=True))
    for t in threads:
        t.start()
    start.wait()
    t0 = time.monotonic()
    stop.wait(duration_s)
    stop.set()
    for t in threads:
        t.join(timeout_s + 5)
    stats.duration_s = time.monotonic() - t0
    return stats


def upload_ready(base_url: str, api_key: str, archive, timeout_s: float = 120.0) -> str:
    """Upload ``archive`` and wait for its job -> the ready map's id."""
    from cloudvision_vps.client import Client

    with Client(base_url, api_key=api_key, timeout=60) as cv:
        job = cv.upload_map(archive, name="reliability")
        cv.wait_for_job(job, timeout=timeout_s, poll=0.1)
        return job.map_id
