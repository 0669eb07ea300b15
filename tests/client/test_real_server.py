"""The SDK over real HTTP: ``LocalServer`` (uvicorn subprocess, real app and
engine, loopback port) with an empty temporary store; and the demo stopping it on errors."""
from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

pytest.importorskip("uvicorn")
pytest.importorskip("cloudvision_vps.server.app")

import cloudvision_vps.client as cv  # noqa: E402
from cloudvision_vps import demo  # noqa: E402
from cloudvision_vps.localserver import LocalServer  # noqa: E402


@pytest.fixture
def server(tmp_path):
    s = LocalServer(tmp_path / "store", tmp_path / "server.log", timeout_s=120).start()
    yield s
    s.stop()


def test_sdk_over_real_http(server, toy_map_dir):
    with cv.Client(server.url, server.keys["admin"], retries=0) as admin, \
            cv.Client(server.url, server.keys["robot"], retries=0) as robot:
        assert admin.list_maps() == []
        with pytest.raises(cv.PermissionDeniedError):
            robot.upload_map(toy_map_dir)
        job = admin.wait_for_job(admin.upload_map(toy_map_dir, name="toy"), timeout=120, poll=0.2)
        info = robot.get_map(job.map_id)
        assert info.ready and info.num_images == 6 and info.name == "toy"
        with pytest.raises(cv.InvalidInputError):  # camera size differs from the image's
            robot.localize(job.map_id, np.zeros((10, 10, 3), np.uint8),
                           cv.Camera.pinhole(64, 48, 50, 50, 31.5, 23.5))

    async def listing():
        async with cv.AsyncClient(server.url, server.keys["robot"]) as c:
            return await c.list_maps()

    assert [m.map_id for m in asyncio.run(listing())] == [job.map_id]
    server.stop()
    assert server.proc.poll() is not None
    with cv.Client(server.url, server.keys["admin"], retries=1, backoff=0.01) as c:
        with pytest.raises(cv.ConnectError):
            c.list_maps()


def test_demo_stops_the_server_on_error(tmp_path, monkeypatch, toy_map_dir):
    world = tmp_path / "world"
    (world / "robot" / "images").mkdir(parents=True)
    (world / "robot" / "camera.json").write_text(json.dumps(
        cv.Camera.pinhole(64, 48, 50, 50, 31.5, 23.5).to_dict()))
    (world / "robot" / "poses.txt").write_text("000000.png 0 0 0 0 0 0 1\n")
    monkeypatch.setattr(demo, "ensure_world", lambda out, preset, seed: world)
    monkeypatch.setattr(demo, "ensure_map", lambda scout, out, params: toy_map_dir)
    started = []

    class Recording(LocalServer):
        def start(self):
            started.append(self)
            return super().start()

    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "LocalServer", Recording)
    monkeypatch.setattr(cv.Client, "upload_map", interrupted)
    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(demo.DemoOptions(workdir=tmp_path, progress=False))
    (s,) = started
    assert s.proc is not None and s.proc.poll() is not None, "server left running"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("store-")]
