"""Hostile inputs against a real server: decompression bombs, broken and mislabelled images,
bad intrinsics, hostile map ids, zip-slip and zip bombs, oversized uploads."""
from __future__ import annotations

import json
import time
from pathlib import Path
from urllib.parse import quote

import httpx
import pytest

from reliability import data, procs

ROBOT, SCOUT, ADMIN = (procs.headers(r) for r in ("robot", "scout", "admin"))


def localize(server, image: bytes, camera: dict | str, filename="q.png", ctype="image/png",
             map_id=None):
    request = camera if isinstance(camera, str) else json.dumps({"camera": camera})
    return httpx.post(f"{server.base_url}/v1/maps/{map_id or server.map_id}/localize",
                      headers=ROBOT, timeout=30, files={"image": (filename, image, ctype)},
                      data={"request": request})


def error_code(r) -> str:
    return r.json()["error"]["code"]


@pytest.mark.parametrize("declared", ["camera", "query"])
def test_png_bomb_refused_before_decoding(server, query, declared):
    image, camera = query
    bomb = data.png_bomb(30000, 30000, payload_mb=64)
    cam = {**camera, "width": 30000, "height": 30000} if declared == "camera" else camera
    localize(server, image, camera)  # warm
    rss0 = server.rss()
    r = localize(server, bomb, cam)
    growth = (server.rss() - rss0) / 2**20
    assert r.status_code == 422 and error_code(r) == "invalid_image", r.text
    assert "30000x30000" in r.json()["error"]["message"]
    assert growth < 32, growth  # decoding it would take 2.7 GB: refused from the header


def test_truncated_and_mislabelled_images(server, query):
    image, camera = query
    jpeg = data.jpeg_of(image)
    cases = {
        "png truncated": (image[: len(image) // 2], "q.png", "image/png", 422),
        "jpeg truncated": (jpeg[: len(jpeg) // 2], "q.jpg", "image/jpeg", 422),
        "jpeg labelled png": (jpeg, "q.png", "image/png", 200),
        "png labelled jpeg": (image, "q.jpg", "image/jpeg", 200),
        "bmp labelled png": (data.bmp_of(image), "q.png", "image/png", 422),
        "text labelled png": (b"GET / HTTP/1.1\r\n" * 20, "q.png", "image/png", 422),
        "png header only": (image[:33], "q.png", "image/png", 422),
    }
    for what, (blob, name, ctype, expected) in cases.items():
        r = localize(server, blob, camera, name, ctype)
        assert r.status_code == expected, (what, r.text)
        if expected == 422:
            assert error_code(r) == "invalid_image", (what, r.text)


def test_bad_intrinsics(server, query):
    image, camera = query
    fx, fy, cx, cy = camera["params"]
    as_text = lambda params: json.dumps({"camera": {**camera, "params": params}})  # noqa: E731
    refused = {
        "nan": as_text([float("nan"), fy, cx, cy]),
        "inf": as_text([float("inf"), fy, cx, cy]),
        "negative": as_text([-fx, fy, cx, cy]),
        "zero": as_text([0.0, fy, cx, cy]),
        "too few": as_text([fx, fy, cx]),
        "strings": as_text(["a", fy, cx, cy]),
    }
    for what, text in refused.items():
        r = localize(server, image, text)
        assert r.status_code == 422 and error_code(r) in ("invalid_camera", "invalid_input"), \
            (what, r.text)
    huge = {"fx 1e300": [1e300, 1e300, cx, cy], "cx 1e300": [fx, fy, 1e300, -1e300],
            "fx 1e-300": [1e-300, 1e-300, cx, cy], "fx 1e30": [1e30, fy, cx, cy]}
    for what, params in huge.items():
        r = localize(server, image, as_text(params))
        assert r.status_code in (200, 422), (what, r.text)  # never a server error
        if r.status_code == 200:
            assert r.json()["status"] in ("localized", "not_localized")


def test_image_size_differs_from_camera(server, query):
    image, camera = query
    for w, h in ((camera["width"] + 1, camera["height"]), (camera["height"], camera["width"])):
        r = localize(server, image, {**camera, "width": w, "height": h})
        assert r.status_code == 422 and error_code(r) == "invalid_image", r.text


HOSTILE_IDS = ["..", "../../etc/passwd", "/etc/passwd", "..\\..\\windows", "carte-é",
               "\u202emap", "map\u0000", "ｍａｐ", "a" * 10240, "%2e%2e%2f%2e%2e", "~root",
               "a/../" + "b"]


@pytest.mark.parametrize("raw", HOSTILE_IDS, ids=range(len(HOSTILE_IDS)))
def test_hostile_map_ids(server, query, raw):
    image, camera = query
    map_id = quote(raw, safe="")
    calls = [
        ("get", lambda: httpx.get(f"{server.base_url}/v1/maps/{map_id}", headers=ROBOT)),
        ("job", lambda: httpx.get(f"{server.base_url}/v1/jobs/{map_id}", headers=ROBOT)),
        ("delete", lambda: httpx.delete(f"{server.base_url}/v1/maps/{map_id}", headers=ADMIN)),
        ("localize", lambda: localize(server, image, camera, map_id=map_id)),
    ]
    for what, call in calls:
        r = call()
        assert r.status_code == 404, (what, raw[:40], r.status_code, r.text[:200])
        assert error_code(r) in ("map_not_found", "job_not_found", "not_found"), r.text
        assert str(server.store) not in r.text
        if error_code(r) != "not_found":  # 'no route <path>' echoes the caller's own path
            assert "passwd" not in r.text and "\u202e" not in r.text, r.text
    assert (server.store / "maps").is_dir()  # nothing was deleted


def _upload(server, body, **kw):
    return httpx.post(f"{server.base_url}/v1/maps", content=body, timeout=60,
                      headers={**SCOUT, "Content-Type": "application/octet-stream"}, **kw)


def _job_end(server, job_id, timeout=30.0) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        job = httpx.get(f"{server.base_url}/v1/jobs/{job_id}", headers=ROBOT).json()
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} still {job['state']}")


@pytest.fixture(scope="module")
def hostile_archives(archive):
    return {
        "zip-slip ../": data.zip_slip(archive, "../../evil-slip.txt"),
        "zip-slip absolute": data.zip_slip(archive, "/tmp/evil-abs.txt"),
        "zip-slip nested": data.zip_slip(archive, "images/../../../evil-nested.txt"),
        "symlink entry": data.zip_symlink(archive),
        "zip bomb": data.zip_bomb(archive, inflated_mb=64),
    }


def test_not_a_map_archive_refused_at_once(server):
    for what, body in {"not a zip": b"PK\x03\x04" + b"\0" * 1000,
                       "text": b"definitely not a zip archive"}.items():
        r = _upload(server, body)
        assert r.status_code == 422 and error_code(r) == "invalid_map_archive", (what, r.text)
        assert str(server.store) not in r.text and "/uploads/" not in r.text, (what, r.text)


def test_hostile_archives_fail_cleanly(server, hostile_archives):
    for what, body in hostile_archives.items():
        rss0 = server.rss()
        r = _upload(server, body)
        assert r.status_code == 202, (what, r.text)
        job = _job_end(server, r.json()["job"]["job_id"])
        assert job["state"] == "failed" and job["message"].startswith("invalid map"), \
            (what, job)
        info = httpx.get(f"{server.base_url}/v1/maps/{job['map_id']}", headers=ROBOT).json()
        assert info["state"] == "failed", (what, info)
        assert not (server.store / "maps" / job["map_id"]).exists(), what
        assert (server.rss() - rss0) / 2**20 < 64, what
    root = server.store.parent
    for evil in ("evil-slip.txt", "evil-nested.txt"):
        assert not list(root.rglob(evil)), evil
    assert not (server.store.parent.parent / "evil-slip.txt").exists()
    assert not Path("/tmp/evil-abs.txt").exists()


def test_failure_reasons_do_not_leak_server_paths(server, hostile_archives):
    r = _upload(server, hostile_archives["zip-slip ../"])
    job = _job_end(server, r.json()["job"]["job_id"])
    info = httpx.get(f"{server.base_url}/v1/maps/{job['map_id']}", headers=ROBOT).json()
    for text in (job["message"], info["message"]):
        assert str(server.store) not in text and "/uploads/" not in text, text


def test_oversized_uploads_413(server):
    limit = 5_000_000
    r = _upload(server, b"\0" * (limit + 1))
    assert r.status_code == 413 and error_code(r) == "payload_too_large", r.text

    def chunks():  # no Content-Length: refused while streaming
        for _ in range(limit // 65536 + 2):
            yield b"\0" * 65536

    r = _upload(server, chunks())
    assert r.status_code == 413 and error_code(r) == "payload_too_large", r.text
    time.sleep(0.2)
    assert list((server.store / "uploads").iterdir()) == []  # nothing left behind
