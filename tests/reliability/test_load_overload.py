"""Load and overload against a real uvicorn server (short versions of the bench runs)."""
from __future__ import annotations

import re

import numpy as np
import pytest

from reliability import load, procs

ACCESS = re.compile(r"cloudvision_vps\.server\.access: POST /v1/maps/\S+/localize (\d{3}) "
                    r"([\d.]+)ms")


def server_times(log: str, status: int) -> list[float]:
    """Durations (ms) the server's access log gives for localize answers of ``status``."""
    return [float(ms) for code, ms in ACCESS.findall(log) if int(code) == status]


@pytest.mark.slow
def test_load_8_clients_no_errors(server, query):
    image, camera = query
    stats = load.run_clients(server.base_url, procs.KEYS["robot"], server.map_id, image,
                             camera, clients=8, duration_s=5.0, server_pid=server.pid)
    s = stats.summary()
    assert stats.num_errors == 0 and stats.overloaded == 0, s
    assert stats.ok >= 8, s
    assert np.isfinite(s["p50_ms"]) and s["p50_ms"] <= s["p99_ms"], s


@pytest.mark.slow
def test_overload_answers_503_and_stays_bounded(tmp_path, archive, query):
    """4x capacity: 2 in flight allowed, 8 clients without retries.

    Correctness only: the excess is refused with 503 + Retry-After, nothing else fails and the
    memory stays bounded. How fast a refusal is depends on the machine and its load, so it is
    measured by the bench (``bench/reliability.py``), not asserted here.
    """
    image, camera = query
    env = {"CLOUDVISION_MAX_INFLIGHT": "2", "CLOUDVISION_LOCALIZE_WORKERS": "2",
           "CLOUDVISION_RETRY_AFTER_S": "1"}
    with procs.ServerProcess(tmp_path / "store", env=env, localize_delay_ms=100) as srv:
        map_id = load.upload_ready(srv.base_url, procs.KEYS["scout"], archive)
        load.run_clients(srv.base_url, procs.KEYS["robot"], map_id, image, camera,
                         clients=2, duration_s=0.5)  # warm up: map loaded, pools started
        stats = load.run_clients(srv.base_url, procs.KEYS["robot"], map_id, image, camera,
                                 clients=8, duration_s=5.0, retries=0, timeout_s=10,
                                 server_pid=srv.pid, pause_s=0.02)
        log = srv.log_text()
    s = stats.summary()
    assert stats.num_errors == 0, s  # no client timeout, no other failure
    assert stats.ok > 0 and stats.overloaded > stats.ok, s
    assert stats.retry_after == {1.0}, s
    refused = server_times(log, 503)
    assert len(refused) >= stats.overloaded, (len(refused), s)
    assert s["rss_max_mb"] - s["rss_start_mb"] < 64, s
