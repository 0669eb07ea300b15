"""End to end over a real socket: uvicorn in a subprocess on a free loopback port."""
from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path

import httpx
import pytest

from cloudvision_vps.localserver import free_port, start_process, stop_process

from .fakes import API_KEYS, CAMERA, KEYS, query_image

HERE = Path(__file__).resolve().parent


def _start(cmd: list[str], store: Path, port: int, timeout: float = 30.0, **env_extra):
    env = {**os.environ, "CLOUDVISION_STORE_DIR": str(store),
           "CLOUDVISION_API_KEYS": json.dumps(API_KEYS), "CLOUDVISION_MAX_UPLOAD_BYTES": "5000000",
           "OMP_NUM_THREADS": "1", **env_extra}
    base = f"http://127.0.0.1:{port}"
    return start_process(cmd, base, store.parent / "server.log", timeout, env=env), base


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
    port = free_port()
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
    port = free_port()
    proc, base = _start([sys.executable, "-m", "cloudvision_vps.cli.main", "serve", "--port",
                         str(port), "--store", str(tmp_path / "store")],
                        tmp_path / "store", port, timeout=60,
                        CLOUDVISION_ENGINE=json.dumps({"num_threads": 1}))
    try:
        body = _round_trip(base, archive, query_image(value=2), CAMERA.to_dict(), timeout=60)
        assert {"decode", "total"} <= set(body["timings_ms"])
    finally:
        stop_process(proc)


def _http(sock: socket.socket, raw: bytes) -> tuple[int, dict, bytes]:
    """Send one request on ``sock``; -> status, headers (lower-case), body (Content-Length)."""
    sock.sendall(raw)
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(65536)
        assert chunk, f"connection closed: {buf!r}"
        buf += chunk
    head, _, body = buf.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = dict(line.split(": ", 1) for line in lines[1:])
    headers = {k.lower(): v for k, v in headers.items()}
    while len(body) < int(headers.get("content-length", 0)):
        chunk = sock.recv(65536)
        assert chunk, "connection closed mid-body"
        body += chunk
    return int(lines[0].split()[1]), headers, body


def _raw_localize(map_id: str) -> bytes:
    req = httpx.Request("POST", f"http://127.0.0.1/v1/maps/{map_id}/localize",
                        headers={"Authorization": f"Bearer {KEYS['robot']}"},
                        files={"image": ("q.png", query_image(), "image/png")},
                        data={"request": json.dumps({"camera": CAMERA.to_dict()})})
    head = f"POST {req.url.raw_path.decode()} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
    head += "".join(f"{k}: {v}\r\n" for k, v in req.headers.items() if k.lower() != "host")
    return head.encode() + b"\r\n" + req.read()


def test_a_500_keeps_the_connection_and_bad_headers_get_the_error_body(tmp_path, archive):
    port = free_port()
    proc, base = _start([sys.executable, str(HERE / "serve_fake.py"), str(port)],
                        tmp_path / "store", port, FAKE_FAIL_LOCALIZE="1")
    try:
        scout = {"Authorization": f"Bearer {KEYS['scout']}",
                 "Content-Type": "application/octet-stream"}
        r = httpx.post(f"{base}/v1/maps", content=archive.read_bytes(), headers=scout)
        map_id = r.json()["map_id"]
        t0 = time.monotonic()
        while httpx.get(f"{base}/v1/maps/{map_id}", headers=scout).json()["state"] != "ready":
            assert time.monotonic() - t0 < 30
            time.sleep(0.05)
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            status, headers, body = _http(sock, _raw_localize(map_id))
            assert status == 500 and json.loads(body)["error"]["code"] == "internal"
            assert headers.get("connection") != "close"
            # the same connection answers the next request
            status, _, body = _http(sock, b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
            assert status == 200 and json.loads(body) == {"status": "ok"}
        for bad in (b"X-Bad: a\x00b", b"X-Bad: a\rb", b"X Bad: c"):
            with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
                status, headers, body = _http(
                    sock, b"GET /healthz HTTP/1.1\r\nHost: x\r\n" + bad + b"\r\n\r\n")
                err = json.loads(body)["error"]
                assert status == 400 and err["code"] == "bad_request", (bad, body)
                assert err["request_id"] == headers["x-request-id"], headers
                assert headers["content-type"] == "application/json"
    finally:
        stop_process(proc)
