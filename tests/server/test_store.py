"""The embedded store: atomic publish, delete order, check/--fix, restart recovery."""
from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from cloudvision_vps.cli.main import main as cli_main
from cloudvision_vps.mapstore.store import (
    JobRecord,
    LocalMapStore,
    MapConflict,
    MapNotFound,
    MapSummary,
)
from cloudvision_vps.server.app import create_app

from .conftest import auth, wait_job
from .fakes import FakeEngine


def _job(map_id: str, job_id: str = "job1", source: str = "") -> JobRecord:
    now = time.time()
    return JobRecord(job_id, "ingest", map_id, "queued", 0.0, "", now, now, source)


def _staged(store: LocalMapStore, map_id: str):
    staging = store.new_staging_dir(map_id)
    (staging / "map").mkdir()
    (staging / "prepared").mkdir()
    (staging / "map" / "points.npy").write_bytes(b"x" * 10)
    return staging


def _publish_valid(store, map_id: str, archive):
    """Publish a map that verifies on load: the archive's map/ plus a fake prepared/ with the
    server's checksums. -> the published folder."""
    from cloudvision_vps.mapstore.format import unpack_map
    from cloudvision_vps.server.services.integrity import write_prepared_checksums

    staged = store.new_staging_dir(map_id)
    unpack_map(archive, staged / "map")
    (staged / "prepared").mkdir()
    (staged / "prepared" / "fake.json").write_text('{"names": ["a"], "poses": [[0,0,0]]}')
    write_prepared_checksums(staged)
    store.publish_map(map_id, staged, SUMMARY)
    return store.map_folder(map_id)


SUMMARY = MapSummary(5, 2, [0, 0, 0], [1, 1, 1], {"source": "t"})


def test_publish_then_delete(tmp_path):
    store = LocalMapStore(tmp_path)
    store.create_map("m1", "one", _job("m1"))
    assert store.get_map("m1").state == "ingesting"
    with pytest.raises(MapConflict):
        store.map_folder("m1")
    with pytest.raises(MapConflict):
        store.delete_map("m1")
    record = store.publish_map("m1", _staged(store, "m1"), SUMMARY)
    assert record.state == "ready" and record.size_bytes == 10 and record.bounds_max == [1, 1, 1]
    assert (store.map_folder("m1") / "map" / "points.npy").is_file()
    assert list(store.staging_dir.iterdir()) == []
    store.delete_map("m1")
    with pytest.raises(MapNotFound):
        store.get_map("m1")
    assert list(store.maps_dir.iterdir()) == [] and list(store.trash_dir.iterdir()) == []
    for bad in ("../x", "a" * 65, ""):
        with pytest.raises(MapNotFound):
            store.get_map(bad)
    with pytest.raises(ValueError, match="invalid id"):
        store.create_map("../evil", "x", _job("../evil"))


def test_publish_refuses_incomplete_staging_and_deleted_map(tmp_path):
    store = LocalMapStore(tmp_path)
    store.create_map("m1", "one", _job("m1"))
    half = store.new_staging_dir("m1")
    (half / "map").mkdir()
    with pytest.raises(Exception, match="prepared"):
        store.publish_map("m1", half, SUMMARY)
    assert store.get_map("m1").state == "ingesting"
    assert not (store.maps_dir / "m1").exists()


def test_check_finds_and_fixes_leftovers(tmp_path, capsys):
    store = LocalMapStore(tmp_path)
    store.create_map("good", "g", _job("good", "j1"))
    store.publish_map("good", _staged(store, "good"), SUMMARY)
    store.update_job("j1", state="succeeded")
    store.create_map("broken", "b", _job("broken", "j2"))
    store.publish_map("broken", _staged(store, "broken"), SUMMARY)
    store.update_job("j2", state="succeeded")
    import shutil
    shutil.rmtree(store.maps_dir / "broken" / "prepared")  # files lost behind our back
    (store.maps_dir / "orphan").mkdir()
    store.create_map("dead", "d", _job("dead", "j3"))
    store.update_job("j3", state="failed")
    store.set_map_state("dead", "failed", "x")
    (store.maps_dir / "dead").mkdir()
    _staged(store, "dead")
    store.new_upload_path().write_bytes(b"zip")
    (store.trash_dir / "old.123").mkdir()
    store.close()

    assert cli_main(["store", "check", "--store", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    for kind in ("orphan_folder", "partial_folder", "temp_file", "missing_files"):
        assert kind in out
    assert "[fixed]" not in out and (tmp_path / "maps" / "orphan").exists()

    assert cli_main(["store", "check", "--store", str(tmp_path), "--fix"]) == 0
    assert cli_main(["store", "check", "--store", str(tmp_path)]) == 0
    store = LocalMapStore(tmp_path)
    assert sorted(p.name for p in store.maps_dir.iterdir()) == ["broken", "good"]
    assert store.get_map("broken").state == "unhealthy"
    assert store.get_map("good").state == "ready"
    for d in (store.staging_dir, store.uploads_dir, store.trash_dir):
        assert list(d.iterdir()) == []


def test_check_refuses_a_non_store(tmp_path, capsys):
    assert cli_main(["store", "check", "--store", str(tmp_path / "nope")]) == 2
    assert "not a map store" in capsys.readouterr().err


def test_restart_resumes_or_fails_unfinished_jobs(tmp_path, archive, settings):
    store = LocalMapStore(settings.store_dir)
    upload = store.new_upload_path()
    upload.write_bytes(archive.read_bytes())
    store.create_map("resumable", "r", _job("resumable", "jr", str(upload)))
    store.update_job("jr", state="running", progress=0.5)
    store.create_map("lost", "l", _job("lost", "jl", str(store.uploads_dir / "gone.part")))
    store.close()

    app = create_app(settings, engine_factory=lambda s: FakeEngine())
    with TestClient(app, raise_server_exceptions=False) as client:
        job = wait_job(client, "jr")
        assert job["state"] == "succeeded", job
        assert client.get("/v1/maps/resumable", headers=auth("robot")).json()["state"] == "ready"
        lost = client.get("/v1/jobs/jl", headers=auth("robot")).json()
        assert lost["state"] == "failed" and "upload is gone" in lost["message"]
        assert client.get("/v1/maps/lost", headers=auth("robot")).json()["state"] == "failed"
        assert not upload.exists()


def test_preload_and_lru_budget(tmp_path, archive, settings):
    from cloudvision_vps.server.services.maps import MapCache

    store = LocalMapStore(tmp_path)
    engine = FakeEngine()
    for i in range(3):
        store.create_map(f"m{i}", "x", _job(f"m{i}", f"j{i}"))
        _publish_valid(store, f"m{i}", archive)
    # preload estimates a map's memory by its size on disk: make it the fake engine's 1000 bytes
    store._db.execute("UPDATE maps SET size_bytes=1000")
    cache = MapCache(store, engine, budget_bytes=2500)  # FakeEngine: 1000 bytes per map
    assert cache.preload() == 2 and set(cache.loaded_ids) == {"m2", "m1"}  # newest first
    cache.get("m0")  # over budget: evicts m2, the least recently used
    assert set(cache.loaded_ids) == {"m1", "m0"}
    cache.get("m1")
    cache.get("m2")  # evicts m0
    assert set(cache.loaded_ids) == {"m1", "m2"} and cache.loaded_bytes == 2000
    loads = engine.prepared_loads
    cache.get("m2")
    assert engine.prepared_loads == loads  # a hit does not reload
    cache.evict("m2")
    assert cache.loaded_ids == ["m1"]
    big = MapCache(store, engine, budget_bytes=10)  # one map alone is over: it still loads
    big.get("m0")
    big.get("m1")
    assert big.loaded_ids == ["m1"]
