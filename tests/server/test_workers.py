"""Several server processes over one embedded store: ``serve --workers 2`` on a loopback port,
and the leader election inside one process (two apps on one store folder)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from cloudvision_vps.localserver import free_port
from cloudvision_vps.server.app import create_app
from cloudvision_vps.server.services.leader import LeaderLock

from .conftest import auth, upload, wait_job
from .fakes import API_KEYS, CAMERA, FakeEngine, query_image

TESTS = Path(__file__).resolve().parents[1]


def test_leader_lock_is_exclusive_and_released(tmp_path):
    a, b = LeaderLock(tmp_path / "leader.lock"), LeaderLock(tmp_path / "leader.lock")
    assert a.try_acquire() and a.held
    assert not b.try_acquire() and not b.held
    a.release()
    assert b.try_acquire()
    assert (tmp_path / "leader.lock").read_text().strip() == str(os.getpid())
    b.release()


def test_follower_records_jobs_and_the_leader_runs_them(settings, archive, monkeypatch):
    from cloudvision_vps.server.services import maps as maps_service

    monkeypatch.setattr(maps_service, "REVALIDATE_S", 0.05)
    settings = settings.model_copy(update={"job_poll_s": 0.05})
    first, second = FakeEngine(), FakeEngine()
    app1 = create_app(settings, engine_factory=lambda s: first)
    app2 = create_app(settings, engine_factory=lambda s: second)
    with TestClient(app1) as c1, TestClient(app2) as c2:
        assert c1.get("/readyz").json()["role"] == "leader"
        assert c2.get("/readyz").json()["role"] == "follower"
        created = upload(c2, archive)  # accepted by the follower ...
        job = wait_job(c2, created["job"]["job_id"])
        assert job["state"] == "succeeded", job
        assert app1.state.services.ingest._taken == {created["job"]["job_id"]}  # ... run here
        assert not app2.state.services.ingest._taken
        r = c2.post(f"/v1/maps/{created['map_id']}/localize", headers=auth("robot"),
                    files={"image": ("q.png", query_image(), "image/png")},
                    data={"request": json.dumps({"camera": CAMERA.to_dict()})})
        assert r.status_code == 200 and r.json()["status"] == "localized", r.text
        assert r.headers["X-Worker"] == str(os.getpid())
        # deleted through the other process: this one stops serving it (record re-read)
        assert c1.delete(f"/v1/maps/{created['map_id']}", headers=auth("admin")).status_code == 204
        time.sleep(0.1)
        r = c2.post(f"/v1/maps/{created['map_id']}/localize", headers=auth("robot"),
                    files={"image": ("q.png", query_image(), "image/png")},
                    data={"request": json.dumps({"camera": CAMERA.to_dict()})})
        assert r.status_code == 404 and r.json()["error"]["code"] == "map_not_found", r.text
    # the leader stopped first: a new app on the store leads at once
    with TestClient(create_app(settings, engine_factory=lambda s: FakeEngine())) as c3:
        assert c3.get("/readyz").json()["role"] == "leader"


# ------------------------------------------------------------------ serve --workers 2
def _readyz(base: str) -> dict | None:
    try:
        with httpx.Client(base_url=base, timeout=2) as c:  # a fresh connection each time
            r = c.get("/readyz")
    except httpx.TransportError:
        return None
    return r.json() if r.status_code == 200 else None


def _poll_readyz(base: str, done, timeout: float, what: str) -> dict[int, str]:
    """Poll /readyz on fresh connections until ``done(seen)`` -> seen {pid: role}."""
    seen: dict[int, str] = {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        body = _readyz(base)
        if body is not None:
            seen[body["pid"]] = body["role"]
            if done(seen):
                return seen
        time.sleep(0.05)
    raise AssertionError(f"{what} in {timeout}s: saw {seen}")


def _workers(base: str, want: int, timeout: float) -> dict[int, str]:
    """Until ``want`` processes answered -> {pid: role}."""
    return _poll_readyz(base, lambda seen: len(seen) >= want, timeout, f"not {want} processes")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _upload(base: str, archive: Path) -> tuple[dict, int]:
    with httpx.Client(base_url=base, timeout=30) as c:
        r = c.post("/v1/maps", params={"name": "w"}, content=archive.read_bytes(),
                   headers={**auth("scout"), "Content-Type": "application/octet-stream"})
    assert r.status_code == 202, r.text
    return r.json(), int(r.headers["X-Worker"])


def _wait_job(base: str, job_id: str, timeout: float) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            with httpx.Client(base_url=base, timeout=5) as c:
                job = c.get(f"/v1/jobs/{job_id}", headers=auth("robot")).json()
            if job["state"] in ("succeeded", "failed"):
                return job
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not end in {timeout}s")


@pytest.mark.timeout(120)
def test_serve_workers_share_one_store(tmp_path, archive):
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(TESTS), "OMP_NUM_THREADS": "1",
           "CLOUDVISION_API_KEYS": json.dumps(API_KEYS), "CLOUDVISION_JOB_POLL_S": "0.2",
           "FAKE_PREPARE_S": "1.5"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "cloudvision_vps.cli.main", "serve", "--workers", "2", "--host",
         "127.0.0.1", "--port", str(port), "--store", str(tmp_path / "store"),
         "--app", "server.fake_app:create_app"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    pids: set[int] = set()
    try:
        roles = _workers(base, 2, timeout=60)
        pids |= set(roles)
        assert sorted(roles.values()) == ["follower", "leader"], roles
        leader = next(p for p, r in roles.items() if r == "leader")
        follower = next(p for p, r in roles.items() if r == "follower")

        # a job accepted by the follower is run by the leader
        for _ in range(30):
            created, by = _upload(base, archive)
            if by == follower:
                break
        else:
            raise AssertionError("no upload reached the follower")
        job = _wait_job(base, created["job"]["job_id"], timeout=30)
        assert job["state"] == "succeeded", job
        map_id = created["map_id"]

        # localize through many connections: both processes answer
        answered = set()
        for i in range(24):
            with httpx.Client(base_url=base, timeout=30) as c:
                r = c.post(f"/v1/maps/{map_id}/localize", headers=auth("robot"),
                           files={"image": ("q.png", query_image(value=i + 1), "image/png")},
                           data={"request": json.dumps({"camera": CAMERA.to_dict()})})
            assert r.status_code == 200 and r.json()["status"] == "localized", r.text
            answered.add(int(r.headers["X-Worker"]))
        assert answered == {leader, follower}

        # SIGKILL the leader in the middle of a job: the other worker takes it over
        created, _ = _upload(base, archive)
        time.sleep(0.3)
        os.kill(leader, signal.SIGKILL)
        roles = _wait_role(base, follower, "leader", timeout=30)
        pids |= set(roles)
        job = _wait_job(base, created["job"]["job_id"], timeout=30)
        assert job["state"] == "succeeded", job
        with httpx.Client(base_url=base, timeout=10) as c:
            m = c.get(f"/v1/maps/{created['map_id']}", headers=auth("robot")).json()
        assert m["state"] == "ready", m
        pids |= set(_workers(base, 2, timeout=60))  # uvicorn started a replacement
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            out = proc.communicate(timeout=30)[0].decode(errors="replace")
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0].decode(errors="replace")
            raise AssertionError(f"serve did not stop on SIGTERM: {out[-3000:]}")
    assert proc.returncode == 0, out[-3000:]
    t0 = time.monotonic()
    while any(_alive(p) for p in pids) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)], (pids, out[-3000:])
    assert "Traceback" not in out, out[-3000:]


def _wait_role(base: str, pid: int, role: str, timeout: float) -> dict[int, str]:
    return _poll_readyz(base, lambda seen: seen.get(pid) == role, timeout,
                        f"process {pid} never answered role {role}")


def test_each_worker_process_gets_its_share_of_the_cores(tmp_path, monkeypatch):
    """serve --workers N without num_threads: each engine runs max(1, cores // N) onnxruntime
    threads (docs/PERFORMANCE.md: 2 x 1 thread at 0.94 of the CPU bound, 1 x 2 at 0.58); a
    num_threads the operator set (flat or in its section) is kept; one process keeps the
    engine's default."""
    from cloudvision_vps.server.core.settings import Settings
    from cloudvision_vps.server.services.engine import engine_options

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    base = dict(store_dir=tmp_path / "store")
    assert engine_options(Settings(**base, workers=2)) == {"num_threads": 2}
    assert engine_options(Settings(**base, workers=8)) == {"num_threads": 1}
    assert engine_options(Settings(**base, workers=1)) == {}
    kept = {"num_threads": 3, "num_references": 10}
    assert engine_options(Settings(**base, workers=2, engine=kept)) == kept
    nested = {"models": {"num_threads": 4}}
    assert engine_options(Settings(**base, workers=2, engine=nested)) == nested
