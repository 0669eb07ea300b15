"""Stored files checked on load (map_unhealthy), path-free failure reasons, crash windows of
the ingest job (store methods and the service), cache eviction on 404."""
from __future__ import annotations

import json
import shutil
import time

import pytest
from fastapi.testclient import TestClient

from cloudvision_vps.mapstore.store import JobNotFound, JobRecord, LocalMapStore
from cloudvision_vps.server.app import create_app
from cloudvision_vps.server.services.integrity import (
    PREPARED_CHECKSUMS,
    verify_published,
    write_prepared_checksums,
)
from cloudvision_vps.server.services.redact import public_reason

from .conftest import auth, upload, wait_job
from .fakes import FakeEngine, query_image

CAMERA = {"model": "PINHOLE", "width": 64, "height": 48, "params": [50.0, 50.0, 32.0, 24.0]}


def _job(map_id: str, job_id: str, state: str = "running", source: str = "") -> JobRecord:
    now = time.time()
    return JobRecord(job_id, "ingest", map_id, state, 0.2, "unpacking", now, now, source)


def _localize(client, map_id: str):
    return client.post(f"/v1/maps/{map_id}/localize", headers=auth("robot"),
                       files={"image": ("q.png", query_image(), "image/png")},
                       data={"request": json.dumps({"camera": CAMERA})})


# ------------------------------------------------------------------ redaction
def test_public_reason_strips_server_paths():
    up = "/srv/store/uploads/ab12.part"
    assert public_reason(f"invalid map: {up}: not a readable ZIP archive", {up: "upload"}) \
        == "invalid map: upload: not a readable ZIP archive"
    staging = "/srv/store/staging/m1.ff"
    text = public_reason(f"OSError: [Errno 28] '{staging}/prepared/x.npy'", {staging: "staging"})
    assert text == "OSError: [Errno 28] 'staging/prepared/x.npy'"
    # unknown absolute paths keep only their last part; URLs and relative paths are untouched
    assert public_reason("cannot open /var/lib/secret/db.sqlite") == "cannot open db.sqlite"
    assert public_reason("s3://bucket/m1/g/map/points.npy and map/x.npy") == \
        "s3://bucket/m1/g/map/points.npy and map/x.npy"


# ------------------------------------------------------------------ checksums
def _published(store: LocalMapStore, archive, map_id: str = "m1"):
    from cloudvision_vps.mapstore.format import unpack_map
    from cloudvision_vps.mapstore.store import MapSummary

    store.create_map(map_id, "x", _job(map_id, f"j-{map_id}", state="queued"))
    staged = store.new_staging_dir(map_id)
    unpack_map(archive, staged / "map")
    (staged / "prepared").mkdir()
    (staged / "prepared" / "fake.json").write_text('{"names": ["a"], "poses": [[0, 0, 0]]}')
    write_prepared_checksums(staged)
    store.publish_map(map_id, staged, MapSummary(1, 1, None, None, {}))
    return store.map_folder(map_id)


def test_verify_published_names_the_damaged_file(tmp_path, archive):
    store = LocalMapStore(tmp_path / "store")
    folder = _published(store, archive)
    assert verify_published(folder) == []
    fake = folder / "prepared" / "fake.json"
    fake.write_text(fake.read_text().replace("0", "1", 1))
    (folder / "prepared" / "extra.bin").write_bytes(b"?")
    points = folder / "map" / "points.npy"
    data = bytearray(points.read_bytes())
    data[-1] ^= 1
    points.write_bytes(bytes(data))
    problems = verify_published(folder)
    assert any(p.startswith("map/points.npy: checksum mismatch") for p in problems), problems
    assert "prepared/fake.json: checksum mismatch (sha256 differs from prepared.sha256.json)" \
        in problems
    assert "prepared/extra.bin: not listed in prepared.sha256.json" in problems
    assert not any(str(tmp_path) in p for p in problems), problems
    (folder / PREPARED_CHECKSUMS).write_text("{not json")
    assert "prepared.sha256.json: unreadable (JSONDecodeError)" in verify_published(folder)
    shutil.rmtree(folder / "map")
    assert any(p.startswith("map: not a map folder") for p in verify_published(folder))


def test_damaged_manifest_is_named_first(tmp_path, archive):
    folder = _published(LocalMapStore(tmp_path / "store"), archive)
    manifest = folder / "map" / "manifest.json"
    doc = json.loads(manifest.read_text())
    entry = doc["files"]["points.npy"]
    entry["sha256"] = ("0" if entry["sha256"][0] != "0" else "1") + entry["sha256"][1:]
    manifest.write_text(json.dumps(doc))
    problems = verify_published(folder)
    assert problems[0].startswith("map/manifest.json: "), problems
    assert problems[1].startswith("map/points.npy: checksum mismatch"), problems
    assert len(problems[1]) < 120, problems[1]  # digests shortened


def test_map_without_prepared_checksums_still_loads(tmp_path, archive):
    folder = _published(LocalMapStore(tmp_path / "store"), archive)
    (folder / PREPARED_CHECKSUMS).unlink()  # ingested by a server before the checksums
    assert verify_published(folder) == []


def test_damaged_map_is_unhealthy_others_keep_serving(settings, engine, archive):
    app = create_app(settings, engine_factory=lambda s: engine)
    with TestClient(app, raise_server_exceptions=False) as c:
        ids = [wait_job(c, upload(c, archive)["job"]["job_id"])["map_id"] for _ in range(2)]
        store = c.app.state.services.store
        assert (store.map_folder(ids[0]) / PREPARED_CHECKSUMS).is_file()  # written at ingest
    bad, good = ids
    fake = settings.store_dir / "maps" / bad / "prepared" / "fake.json"
    fake.write_text(fake.read_text().replace("0", "1", 1))  # same size
    with TestClient(create_app(settings, engine_factory=lambda s: engine),
                    raise_server_exceptions=False) as c:
        info = c.get(f"/v1/maps/{bad}", headers=auth("robot")).json()
        assert info["state"] == "unhealthy", info
        assert info["message"].startswith("prepared/fake.json: checksum mismatch"), info
        assert str(settings.store_dir) not in info["message"]
        r = _localize(c, bad)
        assert r.status_code == 409 and r.json()["error"]["code"] == "map_unhealthy", r.text
        assert "prepared/fake.json" in r.json()["error"]["message"]
        assert _localize(c, good).status_code == 200
        assert c.app.state.services.cache.loaded_ids == [good]


def test_load_failure_is_unhealthy_without_server_paths(settings, engine, archive):
    app = create_app(settings, engine_factory=lambda s: engine)
    with TestClient(app, raise_server_exceptions=False) as c:
        map_id = wait_job(c, upload(c, archive)["job"]["job_id"])["map_id"]
        folder = c.app.state.services.store.map_folder(map_id)
        # valid checksums, but the engine cannot read the artefact
        (folder / "prepared" / "fake.json").write_text("{}")
        write_prepared_checksums(folder)
        c.app.state.services.cache.evict(map_id)
        r = _localize(c, map_id)
        assert r.status_code == 409 and r.json()["error"]["code"] == "map_unhealthy", r.text
        message = c.get(f"/v1/maps/{map_id}", headers=auth("robot")).json()["message"]
        assert message.startswith("prepared map failed to load: KeyError"), message
        assert str(settings.store_dir) not in message


# ------------------------------------------------------------------ failure reasons
def test_unreadable_upload_reason_names_no_server_path(client, settings):
    r = client.post("/v1/maps", content=b"not a zip at all",
                    headers={**auth("scout"), "Content-Type": "application/octet-stream"})
    assert r.status_code == 422 and str(settings.store_dir) not in r.text, r.text
    import io
    import zipfile

    body = io.BytesIO()  # passes the upload's check (a ZIP with a manifest), fails the job's
    with zipfile.ZipFile(body, "w") as zf:
        zf.writestr("manifest.json", "{}")
    r = client.post("/v1/maps", content=body.getvalue(),
                    headers={**auth("scout"), "Content-Type": "application/octet-stream"})
    job = wait_job(client, r.json()["job"]["job_id"])
    assert job["state"] == "failed"
    assert job["message"].startswith("invalid map: upload: "), job
    info = client.get(f"/v1/maps/{job['map_id']}", headers=auth("robot")).json()
    assert info["message"] == job["message"] and str(settings.store_dir) not in info["message"]
    assert "/uploads/" not in info["message"]


def test_engine_failure_reason_names_no_server_path(settings, archive):
    engine = FakeEngine(fail_prepare=True)
    with TestClient(create_app(settings, engine_factory=lambda s: engine),
                    raise_server_exceptions=False) as c:
        job = wait_job(c, upload(c, archive)["job"]["job_id"])
    assert job["message"] == "ingest failed: RuntimeError: engine exploded"


# ------------------------------------------------------------------ store methods
def test_fail_job_and_map_never_fails_a_ready_map(tmp_path, archive):
    store = LocalMapStore(tmp_path / "store")
    _published(store, archive, "ready1")
    store.fail_job_and_map("j-ready1", "ready1", "late failure")
    assert store.get_map("ready1").state == "ready"
    assert store.get_job("j-ready1").state == "failed"
    store.create_map("m2", "x", _job("m2", "j2"))
    store.fail_job_and_map("j2", "m2", "bad archive")
    assert (store.get_map("m2").state, store.get_map("m2").message) == ("failed", "bad archive")
    with pytest.raises(JobNotFound):
        store.fail_job_and_map("nope", "m2", "x")


def test_fail_orphan_maps_uses_the_jobs_reason(tmp_path):
    store = LocalMapStore(tmp_path / "store")
    store.create_map("half", "x", _job("half", "j1"))
    store.update_job("j1", state="failed", message="invalid map: points.npy: bad")
    store.create_map("nojob", "x", _job("nojob", "j2"))
    store.update_job("j2", state="succeeded")
    store.create_map("busy", "x", _job("busy", "j3"))  # still running: left alone
    assert sorted(store.fail_orphan_maps("interrupted")) == ["half", "nojob"]
    assert store.get_map("half").message == "invalid map: points.npy: bad"
    assert store.get_map("nojob").message == "interrupted"
    assert store.get_map("busy").state == "ingesting"
    assert store.fail_orphan_maps("again") == []


def test_clear_staging_removes_only_that_maps_folders(tmp_path):
    store = LocalMapStore(tmp_path / "store")
    mine = [store.new_staging_dir("m1") for _ in range(2)]
    (mine[0] / "map").mkdir()
    other = store.new_staging_dir("m10")
    assert store.clear_staging("m1") == 2
    assert not any(p.exists() for p in mine) and other.is_dir()
    assert list(store.trash_dir.iterdir()) == []
    with pytest.raises(ValueError):
        store.clear_staging("../x")


# ------------------------------------------------------------------ cache
def test_cache_evicts_a_map_deleted_elsewhere(client, ready_map):
    services = client.app.state.services
    assert _localize(client, ready_map).status_code == 200
    assert ready_map in services.cache.loaded_ids
    services.store.delete_map(ready_map)  # as another replica would: this cache never hears
    assert _localize(client, ready_map).status_code == 404
    assert ready_map not in services.cache.loaded_ids
