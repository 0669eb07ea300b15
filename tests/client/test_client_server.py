"""The SDK against the real app (``cloudvision_vps.server.app.create_app``) in-process.

The localization engine is replaced by a lookup double: a query that is pixel-identical to a
database image is localized at that image's pose, anything else is not localized. So the
round trip (pack, upload, ingest, multipart query, decode, answer, parse) is checked end to
end with exact expected poses, without the real models.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import pytest

pytest.importorskip("fastapi")
create_app = pytest.importorskip("cloudvision_vps.server.app").create_app
Settings = pytest.importorskip("cloudvision_vps.server.core.settings").Settings

import cloudvision_vps.client as cv  # noqa: E402
from cloudvision_vps.client import AsyncClient, Client, Pose, Prior  # noqa: E402

from .asgi_sync import AppRunner, SyncASGITransport  # noqa: E402

KEYS = {"robot": "robot-key-for-sdk-tests", "scout": "scout-key-for-sdk-tests",
        "admin": "admin-key-for-sdk-tests"}


@dataclass
class LookupPrepared:
    names: list[str]
    poses: list[list[float]]  # 4x4 flattened
    digests: list[str]

    def save(self, folder: Path) -> None:
        (Path(folder) / "lookup.json").write_text(json.dumps(self.__dict__))


def _digest(rgb: np.ndarray) -> str:
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest()


@dataclass
class LookupEngine:
    calls: list = field(default_factory=list)

    def prepare_map(self, map_data, progress=None):
        import cv2

        digests = []
        for im in map_data.images:
            bgr = cv2.imdecode(np.frombuffer(im.data, np.uint8), cv2.IMREAD_COLOR)
            digests.append(_digest(bgr[..., ::-1]))
        if progress:
            progress(1.0)
        return LookupPrepared([im.name for im in map_data.images],
                              [im.T_map_cam.matrix().ravel().tolist() for im in map_data.images],
                              digests)

    def load_prepared(self, folder: Path):
        return LookupPrepared(**json.loads((Path(folder) / "lookup.json").read_text()))

    def prepared_nbytes(self, prepared, folder) -> int:
        return 1000

    def localize(self, prepared, image_rgb, camera, prior=None, options=None):
        from types import SimpleNamespace

        self.calls.append({"camera": camera, "prior": prior, "options": options})
        d = _digest(image_rgb)
        if d not in prepared.digests:
            return SimpleNamespace(status="not_localized", T_map_cam=None, covariance=None,
                                   confidence=0.0, references=[], num_points=0,
                                   timings_ms={"retrieval": 0.1}, message="no match")
        i = prepared.digests.index(d)
        T = Pose.from_matrix(np.array(prepared.poses[i]).reshape(4, 4))
        return SimpleNamespace(status="localized", T_map_cam=T, covariance=np.eye(6) * 1e-6,
                               confidence=0.99, references=[prepared.names[i]], num_points=77,
                               timings_ms={"retrieval": 0.1, "alignment": 0.2}, message="")


@pytest.fixture
def server(tmp_path):
    engine = LookupEngine()
    settings = Settings(store_dir=tmp_path / "store", api_keys={v: k for k, v in KEYS.items()},
                        max_upload_bytes=5_000_000, preload_maps=False)
    runner = AppRunner(create_app(settings, engine_factory=lambda s: engine)).start()
    yield runner, engine
    runner.stop()


@pytest.fixture
def clients(server):
    runner, _ = server
    made = {role: Client("http://testserver", key, transport=SyncASGITransport(runner), backoff=0)
            for role, key in KEYS.items()}
    yield made
    for c in made.values():
        c.close()


def _db_images(map_dir: Path):
    from cloudvision_vps.mapstore.format import read_map

    return read_map(map_dir).images


def test_upload_ingest_localize_round_trip(clients, server, toy_map_dir):
    _, engine = server
    admin, robot = clients["admin"], clients["robot"]
    sent = []
    job = clients["scout"].upload_map(toy_map_dir, name="toy", progress=lambda s, t: sent.append((s, t)))
    assert sent[-1][0] == sent[-1][1] > 0
    job = robot.wait_for_job(job, timeout=30, poll=0.02)
    assert job.state == "succeeded" and job.kind == "ingest"
    info = robot.get_map(job.map_id)
    assert info.ready and info.name == "toy" and info.num_images == 6 and info.num_points == 200
    assert [m.map_id for m in robot.list_maps()] == [job.map_id]

    images = _db_images(toy_map_dir)
    for k, im in enumerate(images[:3]):
        image = im.data if k == 0 else (toy_map_dir / "images" / im.name)
        if k == 2:  # an RGB array, PNG-encoded by the SDK (image_format='png')
            import cv2
            image = cv2.imdecode(np.frombuffer(im.data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].copy()
        prior = Prior(im.T_map_cam, 0.5, 10.0)
        r = robot.localize(job.map_id, image, im.camera, prior=prior, timestamp=100.5 + k, top_k=4,
                           image_format="png")  # the lookup engine matches pixels exactly
        assert r.localized and r.references == [im.name] and r.timestamp == 100.5 + k
        np.testing.assert_allclose(r.matrix, im.T_map_cam.matrix(), atol=1e-9)
        assert r.covariance.shape == (6, 6) and r.num_points == 77 and r.request_id
        assert r.timings_ms["total"] >= r.timings_ms["decode"] >= 0
        ros = r.to_ros()
        assert ros["header"]["stamp"] == {"sec": 100 + k, "nanosec": 500000000}
    call = engine.calls[-1]
    assert call["options"] == {"top_k": 4}
    np.testing.assert_allclose(call["prior"].T_map_cam.t, images[2].T_map_cam.t, atol=1e-9)

    noise = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    r = robot.localize(job.map_id, noise, images[0].camera)
    assert not r.localized and r.status == "not_localized" and r.T_map_cam is None

    with pytest.raises(cv.PermissionDeniedError):
        robot.delete_map(job.map_id)
    admin.delete_map(job.map_id)
    with pytest.raises(cv.NotFoundError):
        robot.get_map(job.map_id)


def test_errors_from_the_real_app(clients, server, toy_map_dir, tmp_path):
    runner, _ = server
    robot, admin = clients["robot"], clients["admin"]
    with Client("http://testserver", "not-a-valid-key-at-all", transport=SyncASGITransport(runner)) as c:
        with pytest.raises(cv.AuthenticationError) as err:
            c.list_maps()
    assert err.value.status == 401 and err.value.request_id
    with pytest.raises(cv.PermissionDeniedError):
        robot.upload_map(toy_map_dir)
    with pytest.raises(cv.NotFoundError):
        robot.get_map("../../etc")
    with pytest.raises(cv.NotFoundError):
        robot.get_job("nope")
    big = tmp_path / "big.zip"
    big.write_bytes(b"\0" * 6_000_000)
    with pytest.raises(cv.PayloadTooLargeError):
        admin.upload_map(big)
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"PK not really a zip")
    try:
        job = admin.upload_map(junk)
    except cv.APIError as exc:  # refused at upload time, or
        assert exc.status in (400, 422)
    else:  # refused by the ingest job
        with pytest.raises(cv.JobFailedError):
            admin.wait_for_job(job, timeout=30, poll=0.02)

    map_id = admin.wait_for_job(admin.upload_map(toy_map_dir), timeout=30, poll=0.02).map_id
    im = _db_images(toy_map_dir)[0]
    wrong_size = cv.Camera.pinhole(32, 24, 25.0, 25.0, 15.5, 11.5)
    with pytest.raises(cv.InvalidInputError) as err:
        robot.localize(map_id, im.data, wrong_size)
    assert err.value.code == "invalid_image" and "32x24" in err.value.message


def test_async_client_against_the_real_app(server, toy_map_dir):
    runner, _ = server
    images = _db_images(toy_map_dir)

    async def scenario():
        import asyncio

        transport = httpx.ASGITransport(runner.app)
        async with AsyncClient("http://testserver", KEYS["admin"], transport=transport,
                               backoff=0) as c:
            job = await c.wait_for_job(await c.upload_map(toy_map_dir), timeout=30, poll=0.02)
            results = await asyncio.gather(*[
                c.localize(job.map_id, im.data, im.camera, timestamp=float(i), image_format="png")
                for i, im in enumerate(images)])
            return job, results, await c.list_maps()

    job, results, maps = runner.call(scenario())
    assert maps[0].map_id == job.map_id
    for im, r in zip(images, results):
        assert r.localized and r.references == [im.name]
        np.testing.assert_allclose(r.T_map_cam.t, im.T_map_cam.t, atol=1e-9)
