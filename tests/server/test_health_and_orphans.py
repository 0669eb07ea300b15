"""Map health on every read path (issue #17.4) and orphaned partial uploads (#17.5)."""
from __future__ import annotations

import os
import time

from fastapi.testclient import TestClient

from cloudvision_vps.server.app import create_app

from .conftest import auth, upload, wait_job
from .fakes import CAMERA, query_image
from .test_bad_input import assert_error, localize


def _bev(c, map_id):
    return c.get(f"/viewer/api/maps/{map_id}/bev", headers=auth("robot"))


def _flip(path, offset: int = -3) -> bytes:
    data = bytearray(path.read_bytes())
    original = bytes(data)
    data[offset] ^= 0x40  # same size: only the checksum sees it
    path.write_bytes(bytes(data))
    return original


def test_damaged_map_refused_by_the_viewer_and_verified_again(settings, engine, archive):
    settings = settings.model_copy(update={"preload_maps": False})
    with TestClient(create_app(settings, engine_factory=lambda s: engine),
                    raise_server_exceptions=False) as c:
        map_id = wait_job(c, upload(c, archive)["job"]["job_id"])["map_id"]
        points = settings.store_dir / "maps" / map_id / "map" / "points.npy"
        original = _flip(points)
        # not loaded yet: the viewer checks the files before reading them
        r = _bev(c, map_id)
        assert_error(r, 409, "map_unhealthy")
        assert "points.npy" in r.json()["error"]["message"]
        assert c.get(f"/v1/maps/{map_id}", headers=auth("robot")).json()["state"] == "unhealthy"
        assert_error(localize(c, map_id, query_image(), {"camera": CAMERA.to_dict()}), 409,
                     "map_unhealthy")
        # verifying again while still damaged: still unhealthy; only admins may ask
        assert_error(c.post(f"/v1/maps/{map_id}/verify", headers=auth("scout")), 403,
                     "forbidden")
        r = c.post(f"/v1/maps/{map_id}/verify", headers=auth("admin"))
        assert r.status_code == 200 and r.json()["state"] == "unhealthy", r.text
        points.write_bytes(original)  # the operator repairs the file
        r = c.post(f"/v1/maps/{map_id}/verify", headers=auth("admin"))
        assert r.status_code == 200 and r.json()["state"] == "ready", r.text
        assert r.json()["message"] == ""
        assert _bev(c, map_id).status_code == 200
        assert localize(c, map_id, query_image(), {"camera": CAMERA.to_dict()}).status_code \
            == 200
        assert_error(c.post("/v1/maps/nope/verify", headers=auth("admin")), 404,
                     "map_not_found")


def test_repaired_map_is_ready_after_a_restart(settings, engine, archive):
    with TestClient(create_app(settings, engine_factory=lambda s: engine),
                    raise_server_exceptions=False) as c:
        map_id = wait_job(c, upload(c, archive)["job"]["job_id"])["map_id"]
    points = settings.store_dir / "maps" / map_id / "map" / "points.npy"
    original = _flip(points)
    with TestClient(create_app(settings, engine_factory=lambda s: engine),
                    raise_server_exceptions=False) as c:  # detected at start
        assert c.get(f"/v1/maps/{map_id}", headers=auth("robot")).json()["state"] == \
            "unhealthy"
        assert_error(_bev(c, map_id), 409, "map_unhealthy")
    points.write_bytes(original)
    with TestClient(create_app(settings, engine_factory=lambda s: engine),
                    raise_server_exceptions=False) as c:  # verified again at start
        info = c.get(f"/v1/maps/{map_id}", headers=auth("robot")).json()
        assert info["state"] == "ready" and info["message"] == "", info
        assert _bev(c, map_id).status_code == 200


def _part(folder, name: str, age_s: float):
    path = folder / f"{name}.part"
    path.write_bytes(b"PK" + b"\0" * 100)
    t = time.time() - age_s
    os.utime(path, (t, t))
    return path


def test_orphan_uploads_removed_at_start_and_periodically(settings, engine):
    settings = settings.model_copy(update={"orphan_upload_age_s": 60.0,
                                           "orphan_sweep_s": 0.05})
    uploads = settings.store_dir / "uploads"
    uploads.mkdir(parents=True)
    old, fresh = _part(uploads, "old", 3600), _part(uploads, "fresh", 1)
    with TestClient(create_app(settings, engine_factory=lambda s: engine),
                    raise_server_exceptions=False) as c:
        assert not old.exists() and fresh.exists()  # at start: before /readyz answers 200
        later = _part(uploads, "later", 3600)
        t0 = time.monotonic()
        while later.exists():  # the periodic sweep
            assert time.monotonic() - t0 < 10, "not swept"
            time.sleep(0.02)
        assert fresh.exists()
        store = c.app.state.services.store
        assert store.remove_orphan_uploads([fresh], 0.0) == 0 and fresh.exists()  # in use
        assert store.remove_orphan_uploads([], 0.0) == 1 and not fresh.exists()
