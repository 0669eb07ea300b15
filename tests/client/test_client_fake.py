"""SDK behaviour against the in-process fake API: calls, errors, retries, jobs, async twin."""
from __future__ import annotations

import asyncio
import time

import httpx
import numpy as np
import pytest

import cloudvision_vps.client as cv
from cloudvision_vps.client import AsyncClient, Camera, Client, Pose, Prior

from .conftest import ADMIN, ROBOT, SCOUT

CAMERA = Camera.pinhole(64, 48, 50.0, 50.0, 31.5, 23.5)


def test_upload_folder_wait_list_get_delete(make_client, fake, toy_map_dir):
    state, _ = fake
    seen = []
    c = make_client(ADMIN)
    job = c.upload_map(toy_map_dir, name="toy", progress=lambda sent, total: seen.append((sent, total)))
    assert isinstance(job, cv.Job) and job.map_id in state.maps
    body = state.uploads[job.map_id]
    assert body[:2] == b"PK"  # the folder was packed into a ZIP archive
    assert seen[0] == (0, len(body)) and seen[-1] == (len(body), len(body))
    assert all(a[0] <= b[0] for a, b in zip(seen, seen[1:]))
    done = c.wait_for_job(job, timeout=10, poll=0.01)
    assert done.state == "succeeded" and done.progress == 1.0
    (info,) = c.list_maps()
    assert info.map_id == job.map_id and info.name == "toy" and info.ready
    assert c.get_map(job.map_id) == info
    c.delete_map(job.map_id)
    with pytest.raises(cv.NotFoundError) as err:
        c.get_map(job.map_id)
    assert err.value.status == 404 and err.value.code == "map_not_found"
    assert err.value.request_id == "req-1"


def test_upload_archive_file_and_failed_job(make_client, fake, tmp_path):
    state, _ = fake
    bad = tmp_path / "junk.bin"
    bad.write_bytes(b"not a zip" * 100)
    c = make_client(SCOUT)
    job = c.upload_map(bad)
    assert state.uploads[job.map_id] == bad.read_bytes()
    assert state.maps[job.map_id]["name"] == "junk"  # default name: the file stem
    with pytest.raises(cv.JobFailedError) as err:
        c.wait_for_job(job.job_id, timeout=10, poll=0.01)
    assert err.value.job.state == "failed" and "not a map archive" in str(err.value)


def test_wait_for_job_times_out(make_client, fake, toy_map_dir):
    state, _ = fake
    state.polls_to_finish = 10**6
    c = make_client(ADMIN)
    job = c.upload_map(toy_map_dir)
    t0 = time.monotonic()
    with pytest.raises(cv.JobTimeoutError) as err:
        c.wait_for_job(job, timeout=0.2, poll=0.05)
    assert 0.2 <= time.monotonic() - t0 < 5
    assert isinstance(err.value, TimeoutError) and err.value.job.state == "running"


def test_localize_path_bytes_array_round_trip(make_client, fake, toy_map_dir):
    state, _ = fake
    c = make_client(ADMIN)
    map_id = c.wait_for_job(c.upload_map(toy_map_dir), poll=0.01).map_id
    rgb = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    png = cv.encode_png(rgb)
    path = toy_map_dir / "images" / sorted(p.name for p in (toy_map_dir / "images").iterdir())[0]
    robot = make_client(ROBOT)
    for image, nbytes, fname in ((rgb, len(png), "image.png"), (png, len(png), "image.png"),
                                 (path, path.stat().st_size, path.name)):
        prior = Prior(Pose.from_quat_xyzw([0, 0, 0, 1], [1, 2, 3]), 0.5, 5.0)
        r = robot.localize(map_id, image, CAMERA, prior=prior, timestamp=12.25, top_k=3,
                           image_format="png")  # lossless: sent as is (JPEG: test_models.py)
        sent = state.localize_requests[-1]
        assert sent["filename"] == fname
        assert sent["request"]["camera"] == CAMERA.to_dict()
        assert sent["request"]["options"] == {"top_k": 3}
        assert sent["request"]["prior"]["translation"] == [1.0, 2.0, 3.0]
        assert sent["request"]["prior"]["sigma_rotation_deg"] == 5.0
        assert r.localized and r.status == "localized" and r.timestamp == 12.25
        np.testing.assert_allclose(r.T_map_cam.t, [64, 48, nbytes])
        assert r.matrix.shape == (4, 4) and r.covariance.shape == (6, 6)
        assert r.references == ["000001.png"] and r.num_points == 321 and r.map_id == map_id
    robot.localize(map_id, png, CAMERA, top_k=2, deadline_ms=250, image_format="png")
    assert state.localize_requests[-1]["request"]["options"] == {"top_k": 2, "deadline_ms": 250.0}
    # a dict camera works too, and "not localized" is a result, not an error
    r = robot.localize(map_id, png, {"model": "PINHOLE", "width": 4, "height": 3,
                                     "params": [5, 5, 1.5, 1]})
    assert not r.localized and r.T_map_cam is None and r.matrix is None
    assert r.message == "too few inliers"
    with pytest.raises(ValueError, match="not_localized"):
        r.to_ros()


def test_client_side_validation(make_client):
    c = make_client(ROBOT)
    with pytest.raises(ValueError, match="camera: .*PINHOLE takes 4 params"):
        c.localize("m1", b"\x89PNG\r\n\x1a\n....", {"model": "PINHOLE", "width": 4, "height": 3,
                                                     "params": [1, 2]})
    with pytest.raises(ValueError, match="not a PNG or JPEG"):
        c.localize("m1", b"GIF89a", CAMERA)
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        c.localize("m1", np.zeros((4, 4, 3), np.float32), CAMERA)
    with pytest.raises(ValueError, match="top_k"):
        c.localize("m1", np.zeros((4, 4, 3), np.uint8), CAMERA, top_k=0)
    for bad in (0, -5, float("nan"), True, "100"):
        with pytest.raises(ValueError, match="deadline_ms"):
            c.localize("m1", np.zeros((4, 4, 3), np.uint8), CAMERA, deadline_ms=bad)
    with pytest.raises(FileNotFoundError, match="no such map"):
        c.upload_map("/nonexistent/map")


@pytest.mark.parametrize("key, call, exc, code", [
    ("x" * 16, lambda c: c.list_maps(), cv.AuthenticationError, "unauthorized"),
    (ROBOT, lambda c: c.delete_map("m1"), cv.PermissionDeniedError, "forbidden"),
    (SCOUT, lambda c: c.delete_map("m1"), cv.PermissionDeniedError, "forbidden"),
    (ADMIN, lambda c: c.get_job("nope"), cv.NotFoundError, "job_not_found"),
])
def test_errors_map_to_the_tree(make_client, key, call, exc, code):
    with pytest.raises(exc) as err:
        call(make_client(key))
    assert isinstance(err.value, cv.APIError) and isinstance(err.value, cv.CloudVisionError)
    assert err.value.code == code and err.value.request_id == "req-1"


def test_payload_too_large_and_invalid_input(make_client, fake, toy_map_dir, tmp_path):
    state, _ = fake
    c = make_client(ADMIN)
    map_id = c.wait_for_job(c.upload_map(toy_map_dir), poll=0.01).map_id
    state.max_upload_bytes = 100
    with pytest.raises(cv.PayloadTooLargeError):
        c.upload_map(toy_map_dir)
    # the fake accepts any well-formed camera; a wrong one sent raw must come back as 422
    with pytest.raises(cv.InvalidInputError) as err:
        c._run(c._ops.request(cv._core.Send(
            "POST", f"/v1/maps/{map_id}/localize", files={"image": ("a.png", b"x", "image/png")},
            data={"request": '{"camera": {"model": "NOPE"}}'})))
    assert err.value.status == 422 and err.value.code == "invalid_camera"


def test_503_is_retried_honouring_retry_after(make_client, fake):
    state, _ = fake
    state.overload_next, state.retry_after = 2, "0.2"
    c = make_client(ROBOT, retries=3)
    t0 = time.monotonic()
    assert c.list_maps() == []
    assert time.monotonic() - t0 >= 0.4  # two waits of Retry-After
    assert state.calls.count(("GET", "/v1/maps")) == 3
    state.overload_next, state.retry_after = 5, "0"
    with pytest.raises(cv.OverloadedError) as err:
        make_client(ROBOT, retries=1).list_maps()
    assert err.value.retry_after == 0.0 and err.value.status == 503


def test_upload_is_not_retried_on_503(make_client, fake, toy_map_dir):
    state, _ = fake
    state.overload_next = 1
    with pytest.raises(cv.OverloadedError):
        make_client(ADMIN, retries=3).upload_map(toy_map_dir)
    assert state.calls.count(("POST", "/v1/maps")) == 1 and not state.uploads


def test_connect_errors_are_retried_then_raised():
    attempts = []

    def handler(request):
        attempts.append(request.url.path)
        if len(attempts) < 3:
            raise httpx.ConnectError("refused", request=request)
        return httpx.Response(200, json={"maps": []})

    with Client("http://x", "k" * 16, transport=httpx.MockTransport(handler), backoff=0.0) as c:
        assert c.list_maps() == [] and len(attempts) == 3
    attempts.clear()
    with Client("http://x", "k" * 16, transport=httpx.MockTransport(handler), backoff=0.0,
                retries=1) as c:
        with pytest.raises(cv.ConnectError):
            c.list_maps()
    assert len(attempts) == 2


def test_sdk_checks_raise_its_own_error_type(make_client):
    c = make_client(ROBOT)
    bad = [
        lambda: c.localize("m1", np.zeros((4, 4, 3), np.uint8), CAMERA, top_k=0),
        lambda: c.localize("m1", np.zeros((4, 4, 3), np.uint8), CAMERA, timestamp=float("nan")),
        lambda: c.localize("m1", np.zeros((4, 4, 3), np.uint8), CAMERA, timestamp="12"),
        lambda: c.localize("m1", np.zeros((4, 4, 3), np.uint8), "PINHOLE"),
        lambda: c.localize("m1", b"GIF89a", CAMERA),
        lambda: c.localize("", np.zeros((4, 4, 3), np.uint8), CAMERA),
        lambda: c.get_job(""),
        lambda: c.wait_for_job("j1", timeout=0),
        lambda: cv.RetryPolicy(retries=-1),
    ]
    for call in bad:
        with pytest.raises(cv.InvalidArgumentError) as err:
            call()
        assert isinstance(err.value, cv.CloudVisionError) and isinstance(err.value, ValueError)


@pytest.mark.parametrize("fault", [httpx.RemoteProtocolError, httpx.ReadError,
                                   httpx.WriteError])
def test_lost_connections_are_retried_for_idempotent_calls_only(fault, toy_map_dir, tmp_path):
    from cloudvision_vps.mapstore.format import pack_map

    attempts = []

    def handler(request):
        attempts.append(request.url.path)
        if len(attempts) == 1:  # e.g. a keep-alive connection the server had closed
            raise fault("Server disconnected without sending a response.", request=request)
        if request.url.path == "/v1/maps" and request.method == "GET":
            return httpx.Response(200, json={"maps": []})
        return httpx.Response(502)

    with Client("http://x", "k" * 16, transport=httpx.MockTransport(handler), backoff=0.0) as c:
        assert c.list_maps() == [] and len(attempts) == 2
        attempts.clear()
        archive = pack_map(toy_map_dir, tmp_path / "toy.zip")
        with pytest.raises(cv.TransportError):  # an upload may have been received: not resent
            c.upload_map(archive)
        assert attempts == ["/v1/maps"]
        attempts.clear()
        with pytest.raises(cv.ServerError) as err:  # 502 retried, then raised
            c.localize("m1", np.zeros((4, 4, 3), np.uint8), CAMERA)
        assert err.value.status == 502 and len(attempts) == 1 + 3


def test_timeouts_and_garbage_answers():
    def slow(request):
        raise httpx.ReadTimeout("slow", request=request)

    with Client("http://x", "k" * 16, transport=httpx.MockTransport(slow), timeout=1.0) as c:
        with pytest.raises(cv.TimeoutError) as err:
            c.list_maps()
    assert isinstance(err.value, cv.TransportError) and isinstance(err.value, TimeoutError)

    def garbage(request):
        return httpx.Response(500, text="<html>proxy error</html>")

    with Client("http://x", "k" * 16, transport=httpx.MockTransport(garbage)) as c:
        with pytest.raises(cv.ServerError, match="proxy error"):
            c.list_maps()

    def wrong_shape(request):
        return httpx.Response(200, json={"not": "maps"})

    with Client("http://x", "k" * 16, transport=httpx.MockTransport(wrong_shape)) as c:
        with pytest.raises(cv.APIError, match="unexpected answer"):
            c.list_maps()


def test_settings_from_env_and_missing(monkeypatch):
    monkeypatch.delenv("CLOUDVISION_URL", raising=False)
    monkeypatch.delenv("CLOUDVISION_API_KEY", raising=False)
    with pytest.raises(ValueError, match="CLOUDVISION_URL"):
        Client()
    monkeypatch.setenv("CLOUDVISION_URL", "http://h:1")
    with pytest.raises(ValueError, match="CLOUDVISION_API_KEY"):
        Client()
    monkeypatch.setenv("CLOUDVISION_API_KEY", "k" * 16)
    seen = {}

    def handler(request):
        seen.update(request.headers)
        return httpx.Response(200, json={"maps": []})

    with Client(transport=httpx.MockTransport(handler)) as c:
        c.list_maps()
    assert seen["authorization"] == "Bearer " + "k" * 16


def test_async_client_same_calls(fake, toy_map_dir):
    state, runner = fake
    rgb = np.full((48, 64, 3), 7, np.uint8)

    async def scenario():
        transport = httpx.ASGITransport(runner.app)
        async with AsyncClient("http://testserver", ADMIN, transport=transport, backoff=0) as c:
            progress = []
            job = await c.upload_map(toy_map_dir, progress=lambda s, t: progress.append(s))
            job = await c.wait_for_job(job, timeout=10, poll=0.01)
            maps = await c.list_maps()
            results = await asyncio.gather(*[c.localize(job.map_id, rgb, CAMERA, timestamp=i)
                                             for i in range(4)])
            state.overload_next = 1
            info = await c.get_map(job.map_id)
            await c.delete_map(job.map_id)
            with pytest.raises(cv.NotFoundError):
                await c.get_map(job.map_id)
            return progress, maps, results, info

    progress, maps, results, info = runner.call(scenario())
    assert progress[-1] == len(state.uploads[maps[0].map_id])
    assert [r.timestamp for r in results] == [0, 1, 2, 3] and all(r.localized for r in results)
    assert info.ready
