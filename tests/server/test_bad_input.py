"""Bad input answers the documented 4xx with the JSON error body, never a 500."""
from __future__ import annotations

import io
import json
import threading
import zipfile

import numpy as np
import pytest

from .conftest import auth, upload, wait_job
from .fakes import CAMERA, encode_png, query_image


def localize(client, map_id, image: bytes, request, role="robot"):
    body = request if isinstance(request, str) else json.dumps(request)
    return client.post(f"/v1/maps/{map_id}/localize", headers=auth(role),
                       files={"image": ("q.png", image, "image/png")}, data={"request": body})


def assert_error(r, status: int, code: str):
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and body["error"]["code"] == code, body
    assert body["error"]["request_id"] == r.headers["X-Request-ID"]
    assert body["error"]["message"]


def test_localize_answer(client, ready_map, engine):
    prior = {"translation": [1, 2, 3], "rotation": {"x": 0, "y": 0, "z": 0, "w": 1},
             "sigma_translation_m": 0.5, "sigma_rotation_deg": 10}
    r = localize(client, ready_map, query_image(),
                 {"camera": CAMERA.to_dict(), "timestamp": 17.25, "prior": prior,
                  "options": {"top_k": 4, "min_confidence": 0.9, "preset": "fast"}})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "localized" and body["map_id"] == ready_map
    assert body["timestamp"] == 17.25 and body["request_id"] == r.headers["X-Request-ID"]
    assert set(body["T_map_cam"]["rotation"]) == {"x", "y", "z", "w"}
    assert len(body["covariance"]) == 36 and body["num_points"] == 321
    assert {"decode", "total", "align"} <= set(body["timings_ms"])
    call = engine.calls[-1]
    assert call["options"] == {"top_k": 4, "min_confidence": 0.9, "preset": "fast"}
    np.testing.assert_allclose(call["prior"].T_map_cam.t, [1, 2, 3])
    assert call["prior"].sigma_r_deg == 10


def test_not_localized_is_200(client, ready_map):
    r = localize(client, ready_map, query_image(value=0), {"camera": CAMERA.to_dict()})
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "not_localized" and body["T_map_cam"] is None
    assert body["covariance"] is None and body["timestamp"] is None


@pytest.mark.parametrize("camera, code", [
    ({**CAMERA.to_dict(), "params": [float("nan"), 50, 31.5, 23.5]}, "invalid_camera"),
    ({**CAMERA.to_dict(), "params": [-50, 50, 31.5, 23.5]}, "invalid_camera"),
    ({**CAMERA.to_dict(), "params": [50, 50, 31.5]}, "invalid_camera"),
    ({**CAMERA.to_dict(), "model": "FANCY"}, "invalid_camera"),
    ({**CAMERA.to_dict(), "width": -3}, "invalid_camera"),
    ({**CAMERA.to_dict(), "width": 65, "params": [50, 50, 31.5, 23.5]}, "invalid_image"),
])
def test_bad_camera(client, ready_map, camera, code):
    # NaN is not JSON: send it as the literal Python's json writes, which the server refuses
    assert_error(localize(client, ready_map, query_image(), {"camera": camera}), 422, code)


@pytest.mark.parametrize("request_text", [
    "not json", "[1, 2]", json.dumps({"timestamp": 1.0}),
    json.dumps({"camera": CAMERA.to_dict(), "surprise": 1}),
    json.dumps({"camera": CAMERA.to_dict(), "options": {"top_k": 0}}),
    json.dumps({"camera": CAMERA.to_dict(), "options": {"min_confidence": 1.5}}),
    json.dumps({"camera": CAMERA.to_dict(), "options": {"min_confidence": True}}),
    json.dumps({"camera": CAMERA.to_dict(), "options": {"preset": "fastest"}}),
    json.dumps({"camera": CAMERA.to_dict(), "prior": {"translation": [1, 2]}}),
])
def test_bad_request_part(client, ready_map, request_text):
    assert_error(localize(client, ready_map, query_image(), request_text), 422, "invalid_input")


@pytest.mark.parametrize("image", [
    b"", b"hello, not an image", b"\x89PNG\r\n\x1a\n" + b"\0" * 40,
    query_image()[:60],  # a PNG header with a truncated body: decoding fails
])
def test_undecodable_image(client, ready_map, image):
    assert_error(localize(client, ready_map, image, {"camera": CAMERA.to_dict()}),
                 422, "invalid_image")


def test_decompression_bomb_refused_before_decoding(client, ready_map, monkeypatch):
    import cv2

    def no_decode(*a, **k):
        raise AssertionError("decoded a bomb")

    monkeypatch.setattr(cv2, "imdecode", no_decode)
    # a real PNG header declaring 10000 x 10000 pixels (100 MP), body irrelevant
    png = bytearray(query_image())
    png[16:24] = (10000).to_bytes(4, "big") + (10000).to_bytes(4, "big")
    cam = {**CAMERA.to_dict(), "width": 10000, "height": 10000,
           "params": [8000.0, 8000.0, 4999.5, 4999.5]}
    r = localize(client, ready_map, bytes(png), {"camera": cam})
    assert_error(r, 422, "invalid_image")
    assert "limit" in r.json()["error"]["message"]


def test_image_size_differs_from_camera(client, ready_map):
    img = encode_png(np.full((48, 80, 3), 9, np.uint8))
    assert_error(localize(client, ready_map, img, {"camera": CAMERA.to_dict()}),
                 422, "invalid_image")


def test_missing_parts_and_wrong_media_type(client, ready_map):
    r = client.post(f"/v1/maps/{ready_map}/localize", headers=auth("robot"),
                    files={"image": ("q.png", query_image(), "image/png")})
    assert_error(r, 422, "invalid_input")
    r = client.post(f"/v1/maps/{ready_map}/localize", headers=auth("robot"), json={"a": 1})
    assert_error(r, 415, "unsupported_media_type")


@pytest.mark.parametrize("map_id", ["nope", "..secret", "a%5C..%5Cetc", "a" * 10_000, "-x", "a.b"])
def test_unknown_or_malformed_map(client, map_id):
    for r in (client.get(f"/v1/maps/{map_id}", headers=auth("robot")),
              localize(client, map_id, query_image(), {"camera": CAMERA.to_dict()}),
              client.delete(f"/v1/maps/{map_id}", headers=auth("admin"))):
        assert_error(r, 404, "map_not_found")
        assert "etc" not in r.json()["error"]["message"]


def test_traversal_paths_never_reach_the_store(client):
    r = client.get("/v1/maps/../../etc/passwd", headers=auth("robot"))
    assert r.status_code == 404 and "error" in r.json()
    assert_error(client.get("/v1/jobs/..x", headers=auth("robot")), 404, "job_not_found")
    assert_error(client.get("/v1/jobs/unknown", headers=auth("robot")), 404, "job_not_found")


def test_unknown_route_and_method(client):
    assert_error(client.get("/v2/whatever"), 404, "not_found")
    assert_error(client.put("/v1/maps", headers=auth("admin")), 405, "method_not_allowed")


def test_oversized_upload_413(client, settings):
    big = b"\0" * (settings.max_upload_bytes + 1)
    r = client.post("/v1/maps", content=big, headers={**auth("scout"),
                    "Content-Type": "application/octet-stream"})
    assert_error(r, 413, "payload_too_large")

    def chunks():  # no Content-Length: refused while streaming
        for _ in range(settings.max_upload_bytes // 65536 + 2):
            yield b"\0" * 65536

    r = client.post("/v1/maps", content=chunks(), headers={**auth("scout"),
                    "Content-Type": "application/octet-stream"})
    assert_error(r, 413, "payload_too_large")
    store = client.app.state.services.store
    assert list(store.uploads_dir.iterdir()) == [] and store.list_maps() == []


def test_upload_media_type_and_empty(client):
    assert_error(client.post("/v1/maps", json={"x": 1}, headers=auth("scout")),
                 415, "unsupported_media_type")
    assert_error(client.post("/v1/maps", content=b"", headers={
        **auth("scout"), "Content-Type": "application/octet-stream"}), 400, "bad_request")


def _corrupt_archives(archive) -> list[bytes]:
    """ZIPs whose central directory and manifest read, but whose content is bad."""
    good = archive.read_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    evil = io.BytesIO()
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr("manifest.json", "{}")
        zf.writestr("../../escape.txt", "x")
    return [bytes(flipped), evil.getvalue()]


def test_unreadable_archive_refused_at_once(client, archive):
    store = client.app.state.services.store
    no_manifest = io.BytesIO()
    with zipfile.ZipFile(no_manifest, "w") as zf:
        zf.writestr("points.npy", "x")
    good = archive.read_bytes()
    for data, why in [(b"garbage" * 100, "not a ZIP"), (good[: len(good) // 2], "not a ZIP"),
                      (no_manifest.getvalue(), "no manifest.json")]:
        r = client.post("/v1/maps", content=data, headers={
            **auth("scout"), "Content-Type": "application/octet-stream"})
        assert_error(r, 422, "invalid_map_archive")
        assert why in r.json()["error"]["message"]
    assert store.list_maps() == [] and store.list_jobs() == []
    assert list(store.uploads_dir.iterdir()) == []


def test_corrupt_archive_fails_job_and_leaves_no_map(client, archive):
    store = client.app.state.services.store
    for data in _corrupt_archives(archive):
        r = client.post("/v1/maps", content=data, headers={
            **auth("scout"), "Content-Type": "application/octet-stream"})
        assert r.status_code == 202
        job = wait_job(client, r.json()["job"]["job_id"])
        assert job["state"] == "failed" and job["message"].startswith("invalid map"), job
        m = client.get(f"/v1/maps/{job['map_id']}", headers=auth("robot")).json()
        assert m["state"] == "failed" and m["message"]
        assert_error(localize(client, job["map_id"], query_image(),
                              {"camera": CAMERA.to_dict()}), 409, "conflict")
    assert list(store.maps_dir.iterdir()) == []
    assert list(store.staging_dir.iterdir()) == [] and list(store.uploads_dir.iterdir()) == []
    assert not (store.root.parent / "escape.txt").exists()


def test_engine_failure_leaves_no_map(client, archive, engine):
    engine.fail_prepare = True
    created = upload(client, archive)
    job = wait_job(client, created["job"]["job_id"])
    assert job["state"] == "failed" and "engine exploded" in job["message"]
    store = client.app.state.services.store
    assert list(store.maps_dir.iterdir()) == [] and list(store.staging_dir.iterdir()) == []


def test_overloaded_503_with_retry_after(client, ready_map, engine, settings):
    engine.gate = threading.Event()
    results = []

    def call():
        results.append(localize(client, ready_map, query_image(), {"camera": CAMERA.to_dict()}))

    threads = [threading.Thread(target=call) for _ in range(settings.max_inflight)]
    for t in threads:
        t.start()
    limiter = client.app.state.services.limiter
    for _ in range(500):
        if limiter.current == settings.max_inflight:
            break
        threading.Event().wait(0.01)
    assert limiter.current == settings.max_inflight
    r = localize(client, ready_map, query_image(), {"camera": CAMERA.to_dict()})
    assert_error(r, 503, "overloaded")
    assert r.headers["Retry-After"] == str(settings.retry_after_s)
    engine.gate.set()
    for t in threads:
        t.join(10)
    assert [x.status_code for x in results] == [200] * settings.max_inflight
    assert limiter.current == 0
    text = client.get("/metrics").text
    assert 'outcome="overloaded"' in text and "cloudvision_localize_inflight 0.0" in text


def test_delete_removes_map_and_evicts(client, ready_map):
    assert localize(client, ready_map, query_image(), {"camera": CAMERA.to_dict()}).status_code == 200
    services = client.app.state.services
    assert ready_map in services.cache.loaded_ids
    assert client.delete(f"/v1/maps/{ready_map}", headers=auth("admin")).status_code == 204
    assert ready_map not in services.cache.loaded_ids
    assert not (services.store.maps_dir / ready_map).exists()
    assert_error(client.get(f"/v1/maps/{ready_map}", headers=auth("robot")), 404, "map_not_found")
    assert_error(client.delete(f"/v1/maps/{ready_map}", headers=auth("admin")), 404,
                 "map_not_found")


def test_validation_error_of_fastapi_is_wrapped(client):
    r = client.post("/v1/maps", params={"name": "x" * 500}, content=b"1",
                    headers={**auth("scout"), "Content-Type": "application/octet-stream"})
    assert_error(r, 422, "invalid_input")


def test_oversized_query_image_413_even_when_streamed(client, ready_map, settings):
    import httpx

    big = b"\x89PNG\r\n\x1a\n" + b"\0" * (settings.max_image_bytes + 10)
    req = httpx.Request("POST", "http://x", files={"image": ("q.png", big, "image/png")},
                        data={"request": json.dumps({"camera": CAMERA.to_dict()})})
    body = req.read()
    headers = {**auth("robot"), "Content-Type": req.headers["Content-Type"]}

    def chunks():
        for i in range(0, len(body), 1 << 16):
            yield body[i:i + (1 << 16)]

    r = client.post(f"/v1/maps/{ready_map}/localize", content=chunks(), headers=headers)
    assert_error(r, 413, "payload_too_large")
    r = client.post(f"/v1/maps/{ready_map}/localize", content=b"--x\r\nbroken",
                    headers={**auth("robot"), "Content-Type": "multipart/form-data; boundary=x"})
    assert r.status_code in (400, 422) and "error" in r.json()
