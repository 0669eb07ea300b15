"""Every endpoint x {no key, wrong key, robot, scout, admin} against a real server matches
the role table of docs/api.md; keys never appear in the server's log or in any body."""
from __future__ import annotations

import json
import re

import httpx
import pytest

from reliability import procs

DOC = procs.REPO / "docs" / "api.md"
WRONG = "wrong-key-but-long-enough-0123456789"
PRINCIPALS = {"no key": {}, "wrong key": {"Authorization": f"Bearer {WRONG}"},
              **{role: procs.headers(role) for role in ("robot", "scout", "admin")},
              "robot x-api-key": {"X-API-Key": procs.KEYS["robot"]}}


def role_table() -> dict[tuple[str, str], dict[str, str]]:
    """docs/api.md's table -> {(METHOD, path): {robot|scout|admin: "open"|"✓"|"✗"}}."""
    rows = {}
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not cells[0].startswith("`"):
            continue
        for method, path in re.findall(r"`(GET|POST|PUT|DELETE|PATCH) ([^`]+)`", cells[0]):
            rows[(method, path)] = dict(zip(("robot", "scout", "admin"), cells[1:]))
    return rows


def operations(base_url: str) -> list[tuple[str, str]]:
    spec = httpx.get(f"{base_url}/openapi.json").json()
    return sorted((m.upper(), p) for p, ops in spec["paths"].items() for m in ops)


SUCCESS = {("POST", "/v1/maps"): 202, ("DELETE", "/v1/maps/{map_id}"): 204,
           ("POST", "/v1/uploads"): 201, ("PATCH", "/v1/uploads/{upload_id}"): 204,
           ("POST", "/v1/uploads/{upload_id}/commit"): 202,
           ("DELETE", "/v1/uploads/{upload_id}"): 204}


def new_upload(server, hdrs: dict, archive, complete: bool) -> str:
    """An upload session of the caller's own key (another key's upload is a 404), or of the
    scout's when the caller may not create one; ``complete``: with every byte sent."""
    data = archive.read_bytes()
    r = httpx.post(f"{server.base_url}/v1/uploads", headers={**hdrs, "Upload-Length": str(len(data))},
                   timeout=30)
    if r.status_code != 201:
        hdrs = procs.headers("scout")
        r = httpx.post(f"{server.base_url}/v1/uploads",
                       headers={**hdrs, "Upload-Length": str(len(data))}, timeout=30)
    upload_id = r.json()["upload_id"]
    if complete:
        httpx.patch(f"{server.base_url}/v1/uploads/{upload_id}", content=data, timeout=30,
                    headers={**hdrs, "Upload-Offset": "0",
                             "Content-Type": "application/offset+octet-stream"}).raise_for_status()
    return upload_id


def call(server, method: str, path: str, hdrs: dict, archive, query, map_id: str):
    url = server.base_url + path.replace("{map_id}", map_id).replace(
        "{job_id}", server.job_id)
    if "{upload_id}" in path:
        upload_id = new_upload(server, hdrs, archive, complete=path.endswith("/commit"))
        url = url.replace("{upload_id}", upload_id)
    if (method, path) == ("POST", "/v1/uploads"):
        return httpx.post(url, headers={**hdrs, "Upload-Length": str(archive.stat().st_size)},
                          timeout=30)
    if (method, path) == ("PATCH", "/v1/uploads/{upload_id}"):
        return httpx.patch(url, content=archive.read_bytes(), timeout=30,
                           headers={**hdrs, "Upload-Offset": "0",
                                    "Content-Type": "application/offset+octet-stream"})
    if path == "/v1/maps/{map_id}/localize":
        image, camera = query
        return httpx.post(url, headers=hdrs, timeout=30,
                          files={"image": ("q.png", image, "image/png")},
                          data={"request": json.dumps({"camera": camera})})
    if (method, path) == ("POST", "/v1/maps"):
        return httpx.post(url, headers={**hdrs, "Content-Type": "application/octet-stream"},
                          content=archive.read_bytes(), timeout=30)
    return httpx.request(method, url, headers=hdrs, timeout=30)


@pytest.fixture(scope="module")
def matrix(server, archive, query):
    """(operation, principal) -> response, for every documented operation."""
    r = httpx.post(f"{server.base_url}/v1/maps", content=archive.read_bytes(), timeout=30,
                   headers={**procs.headers("scout"), "Content-Type": "application/zip"})
    server.job_id = r.json()["job"]["job_id"]  # a job to read
    out = {}
    ops = operations(server.base_url)
    for method, path in ops:
        for who, hdrs in PRINCIPALS.items():
            map_id = server.map_id
            if method == "DELETE":  # each delete that may succeed gets a map of its own
                map_id = spare_map(server, archive)
            out[(method, path, who)] = call(server, method, path, hdrs, archive, query, map_id)
    return ops, out


def spare_map(server, archive) -> str:
    from reliability.load import upload_ready

    return upload_ready(server.base_url, procs.KEYS["scout"], archive)


def test_every_endpoint_is_in_the_role_table(server):
    table = role_table()
    missing = [op for op in operations(server.base_url)
               if op not in table and op[1] not in ("/openapi.json",)]
    assert not missing, f"endpoints missing from docs/api.md's role table: {missing}"


def test_role_matrix_matches_docs(matrix):
    table = role_table()
    ops, responses = matrix
    wrong = []
    for method, path in ops:
        row = table.get((method, path))
        if row is None:
            continue
        for who in PRINCIPALS:
            r = responses[(method, path, who)]
            role = "robot" if who == "robot x-api-key" else who
            cell = row.get(role, "✗" if role in ("no key", "wrong key") else None)
            if set(row.values()) == {"open"}:
                ok = r.status_code == 200
            elif role in ("no key", "wrong key"):
                ok = r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
            elif cell == "✓":
                ok = r.status_code == SUCCESS.get((method, path), 200)
            else:
                ok = r.status_code == 403 and r.json()["error"]["code"] == "forbidden"
            if not ok:
                wrong.append((method, path, who, r.status_code, r.text[:120]))
    assert not wrong, wrong


def test_keys_never_in_logs_or_bodies(server, matrix):
    _, responses = matrix
    secrets = [*procs.KEYS.values(), WRONG]
    log = server.log_text()
    assert "cloudvision_vps.server.access" in log  # the log was captured
    for key in secrets:
        assert key not in log, "an API key appears in the server log"
        for (method, path, who), r in responses.items():
            assert key not in r.text, (method, path, who)
            assert all(key not in v for v in r.headers.values()), (method, path, who)
