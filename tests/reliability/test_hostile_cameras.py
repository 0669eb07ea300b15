"""Cameras and image shapes through the real engine (issue 17): the one-focal models localize
at a non-square size (the dense net scales the camera by unequal factors), tiny and elongated
images are 422, never a 500."""
from __future__ import annotations

import json

import cv2
import httpx
import numpy as np
import pytest

from reliability import procs


def _post(server, image: bytes, camera: dict):
    return httpx.post(f"{server.base_url}/v1/maps/{server.map_id}/localize",
                      headers=procs.headers("robot"), timeout=60,
                      files={"image": ("q.png", image, "image/png")},
                      data={"request": json.dumps({"camera": camera})})


@pytest.mark.parametrize("model", ["SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"])
def test_one_focal_models_through_the_real_engine(server, query, model):
    image, camera = query  # 160 x 120
    fx, fy, cx, cy = camera["params"]
    params = {"SIMPLE_PINHOLE": [fx, cx, cy], "SIMPLE_RADIAL": [fx, cx, cy, -0.01],
              "RADIAL": [fx, cx, cy, -0.01, 0.001]}[model]
    r = _post(server, image, {**camera, "model": model, "params": params})
    assert r.status_code == 200, r.text
    assert r.json()["status"] in ("localized", "not_localized")


@pytest.mark.parametrize("size", [(8, 8), (640, 20), (1280, 40), (20, 640), (15, 480)])
def test_tiny_and_elongated_images_through_the_real_engine(server, size):
    w, h = size
    img = np.full((h, w, 3), 90, np.uint8)
    ok, buf = cv2.imencode(".png", img)
    f = 0.8 * max(w, h)
    r = _post(server, buf.tobytes(), {"model": "PINHOLE", "width": w, "height": h,
                                      "params": [f, f, (w - 1) / 2, (h - 1) / 2]})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_image", r.text
