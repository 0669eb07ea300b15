"""Uploads: Idempotency-Key, the archive checked before the 202, pages of maps and jobs, and
resumable uploads (parts + commit), one of them cut mid-way over a real socket."""
from __future__ import annotations

import hashlib
import json
import os
import socket
import sys
import time
from pathlib import Path

import httpx
import pytest

from cloudvision_vps.localserver import free_port, start_process, stop_process

from .conftest import auth, upload, wait_job
from .fakes import API_KEYS, KEYS, make_archive

OCTET = {"Content-Type": "application/octet-stream"}
PART = {"Content-Type": "application/offset+octet-stream"}


def _post(client, body: bytes, key: str | None = None, role: str = "scout", **params):
    headers = {**auth(role), **OCTET, **({"Idempotency-Key": key} if key else {})}
    return client.post("/v1/maps", content=body, headers=headers, params=params)


@pytest.fixture(scope="module")
def other_archive(tmp_path_factory):
    return make_archive(tmp_path_factory.mktemp("other"), name="other", num_images=4)


# ----------------------------------------------------------------------------- idempotency
def test_same_key_same_body_is_the_same_map(client, archive, other_archive):
    body = archive.read_bytes()
    first = _post(client, body, key="run-42")
    assert first.status_code == 202 and "Idempotent-Replayed" not in first.headers
    again = _post(client, body, key="run-42")
    assert again.status_code == 202 and again.headers["Idempotent-Replayed"] == "true"
    assert again.json()["map_id"] == first.json()["map_id"]
    assert again.json()["job"]["job_id"] == first.json()["job"]["job_id"]
    store = client.app.state.services.store
    assert len(store.list_maps()) == 1 and len(store.list_jobs()) == 1
    # another body with the key: 409, by size before the body is read, else by its hash
    other = other_archive.read_bytes()
    r = _post(client, other, key="run-42")
    assert r.status_code == 409 and r.json()["error"]["code"] == "idempotency_key_reused"
    same_size = bytearray(body)
    same_size[-30] ^= 1  # still a ZIP whose manifest reads (the comment/directory tail)
    r = _post(client, bytes(same_size), key="run-42")
    assert r.status_code in (409, 422), r.text
    if r.status_code == 409:
        assert r.json()["error"]["code"] == "idempotency_key_reused"
    # keys are per API key: the admin's "run-42" is another map
    r = _post(client, body, key="run-42", role="admin")
    assert r.status_code == 202 and r.json()["map_id"] != first.json()["map_id"]
    assert len(store.list_maps()) == 2
    for bad in (b"has space", b"", b"x" * 256, "caf\u00e9".encode()):
        r = client.post("/v1/maps", content=body, headers={**auth("scout"), **OCTET, "Idempotency-Key": bad})
        assert r.status_code == 400, (bad, r.text)


def test_not_an_archive_is_refused_before_a_job(client):
    r = _post(client, b"\x89PNG\r\n\x1a\n" + b"\0" * 100, key="k1")
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_map_archive"
    store = client.app.state.services.store
    assert store.list_maps() == [] and list(store.uploads_dir.iterdir()) == []
    # the refused body did not claim the key
    services = client.app.state.services
    owner = services.keyring.authenticate(KEYS["scout"]).key_id
    assert services.extra["uploads"][0].get(owner, "k1") is None


# ----------------------------------------------------------------------------- pages
def test_maps_and_jobs_come_in_pages(client, archive):
    created = [upload(client, archive, name=f"m{i}") for i in range(5)]
    for c in created:
        wait_job(client, c["job"]["job_id"])
    seen, token, pages = [], None, 0
    while True:
        params = {"limit": 2, **({"page_token": token} if token else {})}
        r = client.get("/v1/maps", params=params, headers=auth("robot"))
        assert r.status_code == 200, r.text
        body = r.json()
        seen += [m["map_id"] for m in body["maps"]]
        pages += 1
        token = body["next_page_token"]
        if token is None:
            break
    assert pages == 3 and seen == [c["map_id"] for c in created]
    everything = client.get("/v1/maps", headers=auth("robot")).json()
    assert [m["map_id"] for m in everything["maps"]] == seen and everything["next_page_token"] is None
    r = client.get("/v1/maps", params={"page_token": "not-a-token"}, headers=auth("robot"))
    assert r.status_code == 400 and "page_token" in r.json()["error"]["message"]
    assert client.get("/v1/maps", params={"limit": 0}, headers=auth("robot")).status_code == 422

    jobs = client.get("/v1/jobs", params={"limit": 3}, headers=auth("robot")).json()
    assert len(jobs["jobs"]) == 3 and jobs["next_page_token"]
    rest = client.get("/v1/jobs", params={"page_token": jobs["next_page_token"]},
                      headers=auth("robot")).json()
    ids = [j["job_id"] for j in jobs["jobs"] + rest["jobs"]]
    assert ids == [c["job"]["job_id"] for c in created] and rest["next_page_token"] is None
    ok = client.get("/v1/jobs", params={"state": ["succeeded", "failed"]}, headers=auth("robot")).json()
    assert len(ok["jobs"]) == 5
    assert client.get("/v1/jobs", params={"state": "queued"}, headers=auth("robot")).json()["jobs"] == []
    one = client.get("/v1/jobs", params={"map_id": created[2]["map_id"]}, headers=auth("robot")).json()
    assert [j["job_id"] for j in one["jobs"]] == [created[2]["job"]["job_id"]]
    assert client.get("/v1/jobs", params={"state": "bogus"}, headers=auth("robot")).status_code == 422
    assert client.get("/v1/jobs").status_code == 401


# ----------------------------------------------------------------------------- resumable
def _start_upload(client, size: int, **params):
    r = client.post("/v1/uploads", headers={**auth("scout"), "Upload-Length": str(size)}, params=params)
    assert r.status_code == 201, r.text
    assert r.headers["Location"] == f"/v1/uploads/{r.json()['upload_id']}"
    return r.json()["upload_id"]


def test_resumable_upload_in_parts(client, archive):
    body = archive.read_bytes()
    sha = hashlib.sha256(body).hexdigest()
    uid = _start_upload(client, len(body), name="parts")
    url = f"/v1/uploads/{uid}"
    cut = [0, 1000, 1001, len(body) // 2, len(body)]
    for a, b in zip(cut[:-1], cut[1:]):
        r = client.patch(url, content=body[a:b], headers={**auth("scout"), **PART, "Upload-Offset": str(a)})
        assert r.status_code == 204 and r.headers["Upload-Offset"] == str(b), r.text
        if a == 1000:  # a part sent again at its old offset: 409 with where to go on
            r = client.patch(url, content=body[a:b], headers={**auth("scout"), **PART, "Upload-Offset": str(a)})
            assert r.status_code == 409 and r.headers["Upload-Offset"] == str(b)
            assert r.json()["error"]["code"] == "offset_mismatch"
    state = client.get(url, headers=auth("scout"))
    assert state.json()["offset"] == len(body) and state.headers["Upload-Offset"] == str(len(body))
    assert client.get(url, headers=auth("robot")).status_code == 403
    assert client.get(url, headers=auth("admin")).status_code == 404  # another key's upload
    r = client.patch(url, content=b"x", headers={**auth("scout"), **PART, "Upload-Offset": str(len(body))})
    assert r.status_code == 413
    r = client.post(f"{url}/commit", params={"sha256": sha}, headers={**auth("scout"), "Idempotency-Key": "parts-1"})
    assert r.status_code == 202, r.text
    created = r.json()
    assert wait_job(client, created["job"]["job_id"])["state"] == "succeeded"
    m = client.get(f"/v1/maps/{created['map_id']}", headers=auth("robot")).json()
    assert m["name"] == "parts" and m["state"] == "ready"
    # the commit's answer lost: committing again answers the same; so does the key on POST /v1/maps
    again = client.post(f"{url}/commit", headers=auth("scout"))
    assert again.status_code == 202 and again.json()["map_id"] == created["map_id"]
    r = _post(client, body, key="parts-1")
    assert r.status_code == 202 and r.json()["map_id"] == created["map_id"]
    assert client.delete(url, headers=auth("scout")).status_code == 204
    assert client.get(url, headers=auth("scout")).status_code == 404


def test_resumable_upload_refusals(client, archive, settings):
    body = archive.read_bytes()
    h = auth("scout")
    assert client.post("/v1/uploads", headers=h).status_code == 400  # no Upload-Length
    r = client.post("/v1/uploads", headers={**h, "Upload-Length": str(settings.max_upload_bytes + 1)})
    assert r.status_code == 413
    uid = _start_upload(client, len(body))
    url = f"/v1/uploads/{uid}"
    r = client.post(f"{url}/commit", headers=h)
    assert r.status_code == 409 and r.json()["error"]["code"] == "upload_incomplete"
    assert client.patch(url, content=body, headers={**h, "Content-Type": "text/plain",
                                                    "Upload-Offset": "0"}).status_code == 415
    assert client.patch(url, content=body, headers={**h, **PART}).status_code == 400  # no offset
    client.patch(url, content=body, headers={**h, **PART, "Upload-Offset": "0"})
    r = client.post(f"{url}/commit", params={"sha256": "0" * 64}, headers=h)
    assert r.status_code == 422 and r.json()["error"]["code"] == "checksum_mismatch"
    assert client.get(url, headers=h).json()["offset"] == len(body)  # kept: the client decides
    assert client.delete(url, headers=h).status_code == 204
    junk = b"not a map archive at all"
    uid = _start_upload(client, len(junk))
    client.patch(f"/v1/uploads/{uid}", content=junk, headers={**h, **PART, "Upload-Offset": "0"})
    r = client.post(f"/v1/uploads/{uid}/commit", headers=h)
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_map_archive"
    assert client.get("/v1/uploads/" + "0" * 32, headers=h).status_code == 404
    assert client.get("/v1/uploads/../../etc", headers=h).status_code == 404
    store = client.app.state.services.store
    assert store.list_maps() == [] and list(store.uploads_dir.iterdir()) == []


# ----------------------------------------------------------------------------- cut mid-way
@pytest.fixture
def live_server(tmp_path):
    port = free_port()
    env = {**os.environ, "CLOUDVISION_STORE_DIR": str(tmp_path / "store"), "OMP_NUM_THREADS": "1",
           "CLOUDVISION_API_KEYS": json.dumps(API_KEYS), "CLOUDVISION_MAX_UPLOAD_BYTES": "50000000"}
    base = f"http://127.0.0.1:{port}"
    proc = start_process([sys.executable, str(Path(__file__).with_name("serve_fake.py")), str(port)],
                         base, tmp_path / "server.log", 60, env=env)
    try:
        yield port, base
    finally:
        stop_process(proc)


def test_upload_cut_mid_way_resumes_from_the_server_offset(live_server, tmp_path):
    port, base = live_server
    archive = make_archive(tmp_path, name="big", num_images=40)
    body = archive.read_bytes()
    scout = {"Authorization": f"Bearer {KEYS['scout']}"}
    uid = httpx.post(f"{base}/v1/uploads", headers={**scout, "Upload-Length": str(len(body))},
                     params={"name": "cut"}).json()["upload_id"]
    half = len(body) // 2
    # one PATCH announcing the whole body; half of it sent, then the connection is killed
    head = (f"PATCH /v1/uploads/{uid} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Authorization: Bearer {KEYS['scout']}\r\nContent-Type: application/offset+octet-stream\r\n"
            f"Upload-Offset: 0\r\nContent-Length: {len(body)}\r\n\r\n").encode()
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.sendall(head + body[:half])
    time.sleep(1.0)  # let the server take in what was sent
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
    sock.close()  # RST: the connection dies mid-body
    offset = None
    for _ in range(100):  # the server notices the broken connection
        state = httpx.get(f"{base}/v1/uploads/{uid}", headers=scout).json()
        if state["offset"] == offset:
            break
        offset = state["offset"]
        time.sleep(0.1)
    assert 0 < offset <= half, (offset, half)
    r = httpx.patch(f"{base}/v1/uploads/{uid}", content=body[offset:],
                    headers={**scout, **PART, "Upload-Offset": str(offset)})
    assert r.status_code == 204 and r.headers["Upload-Offset"] == str(len(body)), r.text
    r = httpx.post(f"{base}/v1/uploads/{uid}/commit", headers=scout,
                   params={"sha256": hashlib.sha256(body).hexdigest()})
    assert r.status_code == 202, r.text
    map_id = r.json()["map_id"]
    t0 = time.monotonic()
    while (m := httpx.get(f"{base}/v1/maps/{map_id}", headers=scout).json())["state"] == "ingesting":
        assert time.monotonic() - t0 < 30
        time.sleep(0.05)
    assert m["state"] == "ready" and m["num_images"] == 40, m


def test_openapi_names_operations_and_declares_headers():
    from cloudvision_vps.server.app import create_app
    from cloudvision_vps.server.core.settings import Settings

    schema = create_app(Settings(_env_file=None), engine_factory=lambda s: None).openapi()
    ops = {op["operationId"]: op for p in schema["paths"].values() for op in p.values()}
    assert {"create_map", "list_maps", "list_jobs", "get_job", "create_upload", "append_upload",
            "commit_upload", "localize"} <= set(ops)
    create = ops["create_map"]
    assert any(p["name"] == "Idempotency-Key" and p["in"] == "header" for p in create["parameters"])
    assert "Idempotent-Replayed" in create["responses"]["202"]["headers"]
    assert "Upload-Offset" in ops["append_upload"]["responses"]["204"]["headers"]
    assert "Location" in ops["create_upload"]["responses"]["201"]["headers"]
    for op in ops.values():
        for status, resp in op["responses"].items():
            assert "X-Request-ID" in resp["headers"], (op["operationId"], status)
            if status == "503":
                assert "Retry-After" in resp["headers"]
    assert not {"409", "413", "415"} & set(ops["list_maps"]["responses"])
    assert {"limit", "page_token"} <= {p["name"] for p in ops["list_maps"]["parameters"]}
