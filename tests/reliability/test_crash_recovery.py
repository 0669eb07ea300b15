"""Crashes during upload and ingest: random SIGKILLs of a real server, and the exact
windows between the ingest job's writes, reproduced by leaving the store as a kill there
would and starting the app on it."""
from __future__ import annotations

import shutil
import time

import pytest

from cloudvision_vps.mapstore.store import JobRecord, LocalMapStore
from reliability import crash, procs
from reliability.inproc import app_on, ingest, wait_settled


@pytest.mark.slow
def test_sigkill_during_upload_and_ingest(tmp_path, archive, query):
    image, camera = query
    # kills land inside the streamed upload and inside prepare_map (the bench: anywhere)
    rounds = crash.run_crashes(tmp_path / "store", archive, image, camera, rounds=3, seed=1,
                               window=(0.2, 0.8))
    assert [r.phase for r in rounds] == ["upload", "ingest", "upload"]
    problems = [(r.phase, r.kill_after_s, r.state_at_kill, p) for r in rounds for p in r.problems]
    assert not problems, problems


# ------------------------------------------------------------------ exact crash windows
@pytest.fixture
def ready_store(tmp_path, archive):
    """A store with one ready map, its server stopped: -> (store folder, map id, job id)."""
    store_dir = tmp_path / "store"
    with app_on(store_dir) as c:
        map_id, job_id = ingest(c, archive)
        assert c.get(f"/v1/maps/{map_id}", headers=procs.headers("robot")).json()["state"] \
            == "ready"
    return store_dir, map_id, job_id


def _set_job_running(store_dir, job_id):
    store = LocalMapStore(store_dir)
    try:
        store.update_job(job_id, state="running", progress=0.95, message="saving prepared map")
        return store.get_job(job_id)
    finally:
        store.close()


def test_kill_after_publish_before_job_succeeded_keeps_map(ready_store, archive):
    store_dir, map_id, job_id = ready_store
    job = _set_job_running(store_dir, job_id)
    shutil.copyfile(archive, job.source)  # the upload is deleted only after publishing
    with app_on(store_dir) as c:
        maps = {m["map_id"]: m for m in wait_settled(c)}
        assert maps[map_id]["state"] == "ready", maps[map_id]


def test_kill_after_upload_deleted_before_job_succeeded_keeps_map(ready_store):
    store_dir, map_id, job_id = ready_store
    _set_job_running(store_dir, job_id)  # the upload is already gone
    with app_on(store_dir) as c:
        maps = {m["map_id"]: m for m in wait_settled(c)}
        assert maps[map_id]["state"] == "ready", maps[map_id]


def test_kill_between_job_failed_and_map_failed(tmp_path):
    store_dir = tmp_path / "store"
    store = LocalMapStore(store_dir)
    now = time.time()
    job = JobRecord(job_id="j1", kind="ingest", map_id="m1", state="running", progress=0.2,
                    message="unpacking", created_at=now, updated_at=now, source="")
    store.create_map("m1", "half failed", job)
    store.update_job("j1", state="failed", message="invalid map: points.npy: bad")
    store.close()
    with app_on(store_dir) as c:
        maps = {m["map_id"]: m for m in wait_settled(c, timeout=5)}
        assert maps["m1"]["state"] == "failed", maps["m1"]


def test_resumed_job_leaves_no_staging_folder(tmp_path, archive):
    store_dir = tmp_path / "store"
    store = LocalMapStore(store_dir)
    upload = store.new_upload_path()
    shutil.copyfile(archive, upload)
    now = time.time()
    job = JobRecord(job_id="j1", kind="ingest", map_id="m1", state="running", progress=0.3,
                    message="preparing map", created_at=now, updated_at=now, source=str(upload))
    store.create_map("m1", "killed mid-ingest", job)
    staging = store.new_staging_dir("m1")  # what the killed run was assembling
    (staging / "map").mkdir()
    store.close()
    with app_on(store_dir) as c:
        maps = {m["map_id"]: m for m in wait_settled(c)}
        assert maps["m1"]["state"] == "ready", maps["m1"]
        findings = c.app.state.services.store.check()
    assert findings == [], findings
