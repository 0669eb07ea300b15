"""docs/api.md says what the server sends: the localize answer's keys and ``timings_ms``
stages (real server, real engine), and the error codes it documents."""
from __future__ import annotations

import json
import re
from pathlib import Path

import httpx

from reliability import procs

API_MD = Path(__file__).resolve().parents[2] / "docs" / "api.md"


def documented_answer() -> tuple[set[str], set[str]]:
    """(keys of the documented localize answer, keys of its timings_ms)."""
    text = API_MD.read_text()
    block = text.split("Answer 200", 1)[1].split("```json", 1)[1].split("```", 1)[0]
    timings = re.search(r'"timings_ms": \{(.*?)\}', block).group(1)
    return set(re.findall(r'"(\w+)":', block)), set(re.findall(r'"(\w+)":', timings))


def documented_codes() -> set[str]:
    errors = API_MD.read_text().split("## Errors", 1)[1].split("\n## ", 1)[0]
    return set(re.findall(r"`([a-z_]+)`", errors))


def test_localize_answer_matches_the_docs(server, query):
    image, camera = query
    r = httpx.post(f"{server.base_url}/v1/maps/{server.map_id}/localize",
                   headers=procs.headers("robot"), timeout=60,
                   files={"image": ("q.png", image, "image/png")},
                   data={"request": json.dumps({"camera": camera})})
    assert r.status_code == 200, r.text
    body = r.json()
    keys, timings = documented_answer()
    assert set(body) <= keys, set(body) - keys
    assert set(body["timings_ms"]) == timings, (sorted(body["timings_ms"]), sorted(timings))


def test_error_codes_sent_are_documented(server, query):
    image, camera = query
    url = f"{server.base_url}/v1/maps/{server.map_id}/localize"
    answers = [
        httpx.post(url, headers=procs.headers("robot"), files={"image": ("q", b"x", "a/b")},
                   data={"request": json.dumps({"camera": camera})}),
        httpx.post(url, headers=procs.headers("robot"), files={"image": ("q", image, "a/b")},
                   data={"request": json.dumps({"camera": {**camera, "width": True}})}),
        httpx.post(url, headers=procs.headers("robot"), content=b"x",
                   timeout=30),
        httpx.post(url, timeout=30, files={"image": ("q", image, "a/b")}),
        httpx.get(f"{server.base_url}/v1/maps/nope", headers=procs.headers("robot")),
        httpx.post(f"{server.base_url}/v1/maps/{server.map_id}/verify",
                   headers=procs.headers("robot")),
    ]
    codes = documented_codes()
    for r in answers:
        assert 400 <= r.status_code < 500, r.text
        assert r.json()["error"]["code"] in codes, (r.json(), sorted(codes))
