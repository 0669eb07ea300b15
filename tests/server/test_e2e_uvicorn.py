"""End to end over a real socket: uvicorn in a subprocess on a free loopback port."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from cloudvision_vps.demo import stop_process

from .fakes import API_KEYS, CAMERA, KEYS, query_image

HERE = Path(__file__).resolve().parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(cmd: list[str], store: Path, port: int, timeout: float = 30.0, **env_extra):
    env = {**os.environ, "CLOUDVISION_STORE_DIR": str(store),
           "CLOUDVISION_API_KEYS": json.dumps(API_KEYS), "CLOUDVISION_MAX_UPLOAD_BYTES": "5000000",
           "OMP_NUM_THREADS": "1", **env_extra}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise AssertionError(f"server exited: {proc.stdout.read().decode()[-3000:]}")
        try:
            if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                return proc, base
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise AssertionError(f"server not ready in {timeout}s: {proc.stdout.read().decode()[-3000:]}")


def _round_trip(base: str, archive: Path, image: bytes, camera: dict, timeout: float = 30.0):
    robot = {"Authorization": f"Bearer {KEYS['robot']}"}
    scout = {"Authorization": f"Bearer {KEYS['scout']}"}
    with httpx.Client(base_url=base, timeout=60) as c:
        assert c.get("/healthz").json() == {"status": "ok"}
        r = c.post("/v1/maps", params={"name": "e2e"}, content=archive.read_bytes(),
                   headers={**scout, "Content-Type": "application/octet-stream"})
        assert r.status_code == 202, r.text
        job_id, map_id = r.json()["job"]["job_id"], r.json()["map_id"]
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            job = c.get(f"/v1/jobs/{job_id}", headers=robot).json()
            if job["state"] in ("succeeded", "failed"):
                break
            time.sleep(0.1)
        assert job["state"] == "succeeded", job
        assert c.get(f"/v1/maps/{map_id}", headers=robot).json()["state"] == "ready"
        r = c.post(f"/v1/maps/{map_id}/localize", headers={**robot, "X-Request-ID": "e2e-1"},
                   files={"image": ("q.png", image, "image/png")},
                   data={"request": json.dumps({"camera": camera, "timestamp": 5.0})})
        assert r.status_code == 200, r.text
        body = r.json()
        assert r.headers["X-Request-ID"] == "e2e-1" == body["request_id"]
        assert body["status"] in ("localized", "not_localized") and body["timestamp"] == 5.0
        r = c.post("/v1/maps", content=b"\0" * 5_000_001,
                   headers={**scout, "Content-Type": "application/octet-stream"})
        assert r.status_code == 413 and r.json()["error"]["code"] == "payload_too_large"
        assert c.get("/v1/maps", headers={"Authorization": "Bearer nope"}).status_code == 401
        metrics = c.get("/metrics").text
        assert "cloudvision_localize_stage_seconds_bucket" in metrics
        assert f'map_id="{map_id}"' in metrics
        return body


def test_uvicorn_round_trip_fake_engine(tmp_path, archive):
    port = _free_port()
    proc, base = _start([sys.executable, str(HERE / "serve_fake.py"), str(port)],
                        tmp_path / "store", port)
    try:
        body = _round_trip(base, archive, query_image(), CAMERA.to_dict())
        assert body["status"] == "localized" and body["num_points"] == 321
    finally:
        stop_process(proc)
    assert proc.returncode in (0, -15)


def _real_engine_missing() -> str | None:
    """Why the real engine cannot run here, or None."""
    try:
        from cloudvision_vps.server.engine.networks import resolve_model

        for kind in ("dense_features", "global_descriptor"):
            resolve_model("default", kind)
        from cloudvision_vps.server.engine import Localizer  # noqa: F401
    except (ImportError, FileNotFoundError, KeyError, ValueError) as exc:
        return f"real engine not available yet: {type(exc).__name__}: {exc}"
    return None


def test_uvicorn_round_trip_real_engine(tmp_path, archive):
    reason = _real_engine_missing()
    if reason:
        pytest.skip(reason)
    port = _free_port()
    proc, base = _start([sys.executable, "-m", "cloudvision_vps.cli.main", "serve", "--port",
                         str(port), "--store", str(tmp_path / "store")],
                        tmp_path / "store", port, timeout=60,
                        CLOUDVISION_ENGINE=json.dumps({"num_threads": 1}))
    try:
        body = _round_trip(base, archive, query_image(value=2), CAMERA.to_dict(), timeout=60)
        assert {"decode", "total"} <= set(body["timings_ms"])
    finally:
        stop_process(proc)
