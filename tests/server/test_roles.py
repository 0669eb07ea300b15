"""The role matrix: every endpoint x no key / wrong key / robot / scout / admin."""
from __future__ import annotations

import json

import pytest

from .conftest import auth
from .fakes import CAMERA, KEYS, query_image

WRONG = {"Authorization": "Bearer not-a-key-but-long-enough"}


def _call(client, endpoint: str, headers: dict, map_id: str, job_id: str, archive):
    if endpoint == "list":
        return client.get("/v1/maps", headers=headers)
    if endpoint == "get":
        return client.get(f"/v1/maps/{map_id}", headers=headers)
    if endpoint == "job":
        return client.get(f"/v1/jobs/{job_id}", headers=headers)
    if endpoint == "localize":
        return client.post(f"/v1/maps/{map_id}/localize", headers=headers,
                           files={"image": ("q.png", query_image(), "image/png")},
                           data={"request": json.dumps({"camera": CAMERA.to_dict()})})
    if endpoint == "upload":
        return client.post("/v1/maps", headers={**headers, "Content-Type":
                                                "application/octet-stream"},
                           content=archive.read_bytes())
    if endpoint == "delete":
        return client.delete(f"/v1/maps/{map_id}", headers=headers)
    raise AssertionError(endpoint)


# endpoint -> status for (robot, scout, admin)
MATRIX = {
    "list": (200, 200, 200),
    "get": (200, 200, 200),
    "job": (200, 200, 200),
    "localize": (200, 200, 200),
    "upload": (403, 202, 202),
    "delete": (403, 403, 204),
}


@pytest.mark.parametrize("endpoint", sorted(MATRIX))
def test_role_matrix(client, ready_map, archive, endpoint):
    job_id = _jobs(client)[0]
    for headers, expected in (({}, 401), (WRONG, 401)):
        r = _call(client, endpoint, headers, ready_map, job_id, archive)
        assert r.status_code == expected, (endpoint, r.text)
        assert r.json()["error"]["code"] == "unauthorized"
        assert r.headers["WWW-Authenticate"] == "Bearer"
    for role, expected in zip(("robot", "scout", "admin"), MATRIX[endpoint]):
        r = _call(client, endpoint, auth(role), ready_map, job_id, archive)
        assert r.status_code == expected, (endpoint, role, r.text)
        if expected == 403:
            assert r.json()["error"]["code"] == "forbidden"


def _jobs(client):
    services = client.app.state.services
    return [j.job_id for j in services.store.list_jobs()]


def test_x_api_key_header_and_probes_open(client):
    assert client.get("/v1/maps", headers={"X-API-Key": KEYS["robot"]}).status_code == 200
    for path in ("/healthz", "/readyz", "/metrics"):
        assert client.get(path).status_code == 200, path


def test_keys_never_in_bodies_or_logs(client, caplog):
    caplog.set_level("DEBUG")
    r = client.delete("/v1/maps/abc", headers=auth("robot"))
    r2 = client.get("/v1/maps", headers={"Authorization": "Bearer secret-wrong-key-123456"})
    for key in (*KEYS.values(), "secret-wrong-key-123456"):
        assert key not in r.text and key not in r2.text
        assert key not in caplog.text


def test_keyring_hashes_keys():
    from cloudvision_vps.server.core.auth import KeyRing

    ring = KeyRing({KEYS["scout"]: "scout"})
    assert KEYS["scout"] not in repr(ring.__dict__)
    p = ring.authenticate(KEYS["scout"])
    assert p.role == "scout" and p.has("robot") and not p.has("admin")
    assert ring.authenticate(KEYS["scout"] + "x") is None and ring.authenticate("") is None
    with pytest.raises(ValueError, match="unknown role"):
        KeyRing({"k" * 20: "root"})
