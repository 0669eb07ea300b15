"""Hostile localize requests (issue #17): every one a 4xx with the JSON error body, the
one-focal camera models working at any aspect ratio, bounded JSON, strict numbers; a deep
``manifest.json`` is an invalid map."""
from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from .conftest import auth, wait_job
from .fakes import CAMERA, encode_png, query_image
from .test_bad_input import assert_error, localize


def png(width: int, height: int) -> bytes:
    """A smooth (well compressed), non-black image."""
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    img = np.stack([u // 64 * 9 + 20, v // 64 * 9 + 20, np.full_like(u, 99)], -1).astype(np.uint8)
    return encode_png(img)


@pytest.mark.parametrize("model, params", [
    ("SIMPLE_PINHOLE", [500.0, 319.5, 239.5]),
    ("SIMPLE_RADIAL", [500.0, 319.5, 239.5, -0.05]),
    ("RADIAL", [500.0, 319.5, 239.5, -0.05, 0.01]),
])
@pytest.mark.parametrize("size", [(640, 480), (1024, 768), (333, 500)])
def test_one_focal_models_localize_at_any_aspect(client, ready_map, engine, model, params,
                                                 size):
    w, h = size
    f, cx, cy, *k = params
    camera = {"model": model, "width": w, "height": h,
              "params": [f * w / 640, (w - 1) / 2, (h - 1) / 2, *k]}
    r = localize(client, ready_map, png(w, h), {"camera": camera})
    assert r.status_code == 200, r.text
    assert engine.calls[-1]["camera"].model == model


@pytest.mark.parametrize("size", [(8, 8), (15, 480), (640, 20), (1280, 40), (20, 640)])
def test_tiny_and_elongated_images_are_422(client, ready_map, size):
    w, h = size
    camera = {"model": "PINHOLE", "width": w, "height": h,
              "params": [max(w, h) * 0.8] * 2 + [(w - 1) / 2, (h - 1) / 2]}
    r = localize(client, ready_map, png(w, h), {"camera": camera})
    assert_error(r, 422, "invalid_image")
    assert "small" in r.text or "elongated" in r.text


@pytest.mark.parametrize("params", [
    [5e-324, 50, 31.5, 23.5], [50, 5e-324, 31.5, 23.5], [1e-300, 1e-300, 31.5, 23.5],
    [1e300, 1e300, 31.5, 23.5], [50, 50, 1e300, 23.5], [50, 50, 31.5, -1e9],
    [50, 0.5, 31.5, 23.5], [0.1, 0.1, 31.5, 23.5],
])
def test_implausible_intrinsics_are_invalid_camera(client, ready_map, params):
    r = localize(client, ready_map, query_image(), {"camera": {**CAMERA.to_dict(),
                                                               "params": params}})
    assert_error(r, 422, "invalid_camera")


def test_distortion_out_of_range(client, ready_map):
    camera = {"model": "OPENCV", "width": 64, "height": 48,
              "params": [50, 50, 31.5, 23.5, 1e6, 0, 0, 0]}
    assert_error(localize(client, ready_map, query_image(), {"camera": camera}), 422,
                 "invalid_camera")


@pytest.mark.parametrize("camera", [
    {**CAMERA.to_dict(), "width": True},
    {**CAMERA.to_dict(), "height": 48.5},
    {**CAMERA.to_dict(), "width": "64"},
    {**CAMERA.to_dict(), "params": [True, 50, 31.5, 23.5]},
    {**CAMERA.to_dict(), "params": ["50", 50, 31.5, 23.5]},
    {**CAMERA.to_dict(), "params": [None, 50, 31.5, 23.5]},
    {**CAMERA.to_dict(), "model": "P" * 1000},
])
def test_strict_numbers_in_the_camera(client, ready_map, camera):
    assert_error(localize(client, ready_map, query_image(), {"camera": camera}), 422,
                 "invalid_camera")


def test_integral_floats_are_integers(client, ready_map):
    camera = {**CAMERA.to_dict(), "width": 64.0, "height": 48.0}
    assert localize(client, ready_map, query_image(), {"camera": camera}).status_code == 200


@pytest.mark.parametrize("text", [
    '{"camera": %s, "timestamp": NaN}', '{"camera": %s, "timestamp": Infinity}',
    '{"camera": %s, "timestamp": 1e400}', '{"camera": %s, "timestamp": true}',
    '{"camera": %s, "timestamp": "12.5"}', '{"camera": %s, "options": {"top_k": true}}',
    '{"camera": %s, "prior": {"translation": [1, 2, NaN], "rotation": {"x": 0, "y": 0, '
    '"z": 0, "w": 1}, "sigma_translation_m": 1, "sigma_rotation_deg": 5}}',
])
def test_non_numbers_and_non_finite_numbers_are_422(client, ready_map, text):
    r = localize(client, ready_map, query_image(), text % json.dumps(CAMERA.to_dict()))
    assert_error(r, 422, "invalid_input")


@pytest.mark.parametrize("depth", [9, 50, 2000, 100_000])
def test_deep_json_is_422_not_a_recursion_error(client, ready_map, depth):
    deep = "[" * depth + "]" * depth
    text = '{"camera": %s, "x": %s}' % (json.dumps(CAMERA.to_dict()), deep)
    r = localize(client, ready_map, query_image(), text)
    if len(text) > 64 * 1024:
        assert_error(r, 413, "payload_too_large")
    else:
        assert_error(r, 422, "invalid_input")
        assert "nested" in r.json()["error"]["message"]


def test_lone_surrogates_and_long_keys_are_echoed_safely(client, ready_map):
    for key in ('"\\ud800"', '"' + "k" * 30000 + '"'):
        text = '{"camera": %s, %s: 1}' % (json.dumps(CAMERA.to_dict()), key)
        r = localize(client, ready_map, query_image(), text)
        assert_error(r, 422, "invalid_input")
        assert len(r.json()["error"]["message"]) < 1000


def test_a_500_is_the_json_error_body(client, ready_map, engine):
    engine.fail_localize = True
    r = localize(client, ready_map, query_image(), {"camera": CAMERA.to_dict()})
    assert_error(r, 500, "internal")
    assert "engine bug" not in r.text


def _deep_manifest_archive(archive, depth: int) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(archive) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "manifest.json":
                doc = json.loads(data)
                doc["deep"] = json.loads("[" * 50 + "]" * 50)
                data = json.dumps(doc).replace("[" * 50 + "]" * 50,
                                               "[" * depth + "]" * depth).encode()
            dst.writestr(info, data)
    return out.getvalue()


def test_deep_manifest_is_an_invalid_map(client, archive, tmp_path):
    body = _deep_manifest_archive(archive, 5000)
    r = client.post("/v1/maps", content=body,
                    headers={**auth("scout"), "Content-Type": "application/octet-stream"})
    if r.status_code == 422:  # refused when the upload is checked before its job
        assert_error(r, 422, r.json()["error"]["code"])
        return
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job"]["job_id"])
    assert job["state"] == "failed", job
    assert job["message"].startswith("invalid map"), job
    assert "RecursionError" not in job["message"]
    info = client.get(f"/v1/maps/{r.json()['map_id']}", headers=auth("robot")).json()
    assert info["state"] == "failed"
