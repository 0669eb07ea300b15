"""CloudMapStore against real PostgreSQL + S3 (moto server), in-process."""
from __future__ import annotations

import functools
import time

import pytest

from cloudvision_vps.mapstore.store import MapConflict, MapNotFound, MapSummary
from cloudvision_vps.mapstore.store.cloud import JobLeased
from cloudvision_vps.mapstore.store.factory import open_store
from cloudvision_vps.mapstore.store.s3 import BlobIntegrityError

from .conftest import job_record, make_store, staging_with_toy_map

SUMMARY = MapSummary(400, 6, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], {"source": "toy"})


_job = job_record
_staging = functools.partial(staging_with_toy_map, num_points=400, num_images=6)


@pytest.fixture
def two_stores(cloud_env, tmp_path):
    a = make_store(cloud_env, tmp_path / "a", lease_s=1.0)
    b = make_store(cloud_env, tmp_path / "b", lease_s=1.0)
    yield a, b
    a.close()
    b.close()


def test_publish_download_verify_delete(two_stores):
    a, b = two_stores
    a.create_map("m1", "toy", _job("m1", "j1"))
    with pytest.raises(MapConflict):
        b.map_folder("m1")  # not ready yet
    rec = a.publish_map("m1", _staging(a, "m1"), SUMMARY)
    assert rec.state == "ready" and rec.num_points == 400 and rec.size_bytes > 0
    folder = b.map_folder("m1")
    assert (folder / "prepared" / "arrays.npz").read_bytes() == b"prepared bytes"
    from cloudvision_vps.mapstore.format import verify_map

    assert verify_map(folder / "map") == []
    assert b.map_folder("m1") == folder  # cached: no second download

    # a corrupted object is refused and leaves no cache folder behind
    row = a._map_row("m1")
    key = row["prefix"] + "map/points.npy"
    a.blobs.client.put_object(Bucket=a.blobs.bucket, Key=key, Body=b"tampered")
    c = make_store({"CLOUDVISION_DATABASE_URL": a.config.database_url,
                    "CLOUDVISION_S3_BUCKET": a.config.s3_bucket,
                    "CLOUDVISION_S3_ENDPOINT_URL": a.config.s3_endpoint_url},
                   a.cache_dir.parent / "c", start_heartbeat=False)
    try:
        with pytest.raises(BlobIntegrityError, match="points.npy"):
            c.map_folder("m1")
        assert not any((c.cache_dir / "maps").rglob("*.npy"))
        assert not any(c.tmp_dir.iterdir())
    finally:
        c.close()

    a.delete_map("m1")
    with pytest.raises(MapNotFound):
        b.get_map("m1")
    assert a.blobs.list_keys("m1/") == []


def test_publish_after_delete_or_failure_leaves_no_objects(two_stores):
    a, b = two_stores
    a.create_map("m2", "toy", _job("m2", "j2"))
    b.set_map_state("m2", "failed", "gave up")
    with pytest.raises(MapConflict):
        a.publish_map("m2", _staging(a, "m2"), SUMMARY)
    assert a.get_map("m2").state == "failed" and a.blobs.list_keys("m2/") == []
    with pytest.raises(MapConflict):
        a.create_map("m2", "again", _job("m2", "j3"))


def test_job_lease_blocks_other_replicas_until_it_runs_out(cloud_env, tmp_path):
    a = make_store(cloud_env, tmp_path / "a", lease_s=1.0)
    b = make_store(cloud_env, tmp_path / "b", lease_s=1.0, start_heartbeat=False)
    try:
        a.create_map("m3", "toy", _job("m3", "j3"))
        a.update_job("j3", state="running", progress=0.5)
        time.sleep(1.5)  # past one lease: A's heartbeat keeps it
        with pytest.raises(JobLeased, match="being run by replica"):
            b.update_job("j3", state="failed", message="stolen")
        assert b.claim_unfinished() == [] and b.reap_expired_jobs() == []
        assert b.get_job("j3").state == "running"
        a.close()  # A dies: no more heartbeats
        time.sleep(1.2)
        claimed = b.claim_unfinished()
        assert [j.job_id for j in claimed] == ["j3"]
        b.update_job("j3", state="failed", message="taken over")  # B owns it now
        assert b.get_job("j3").message == "taken over"
    finally:
        a.close()
        b.close()


def test_reaper_fails_jobs_of_a_dead_replica_and_their_maps(cloud_env, tmp_path):
    a = make_store(cloud_env, tmp_path / "a", lease_s=0.6, start_heartbeat=False)
    b = make_store(cloud_env, tmp_path / "b", lease_s=0.6)
    try:
        a.create_map("m4", "toy", _job("m4", "j4"))
        a.update_job("j4", state="running")
        stray = a.blobs.new_generation_prefix("m4")  # an upload A got half-way through
        a.blobs.client.put_object(Bucket=a.blobs.bucket, Key=stray + "map/x", Body=b"1")
        t0 = time.monotonic()
        while a.get_job("j4").state != "failed":
            assert time.monotonic() - t0 < 10, "B's heartbeat did not reap the job"
            time.sleep(0.1)
        assert "lease ran out" in a.get_job("j4").message
        assert a.get_map("m4").state == "failed"
        # metadata first, then objects: the reaper deletes them right after its transaction
        while a.blobs.list_keys("m4/"):
            assert time.monotonic() - t0 < 10, "the dead replica's objects were not removed"
            time.sleep(0.1)
    finally:
        a.close()
        b.close()


def test_check_finds_and_removes_orphans(two_stores):
    a, _ = two_stores
    a.blobs.client.put_object(Bucket=a.blobs.bucket, Key="ghost/abc/map/x", Body=b"1")
    (a.uploads_dir / "left.part").write_bytes(b"x")
    kinds = {(f.kind, f.path) for f in a.check()}
    assert ("orphan_folder", f"s3://{a.blobs.bucket}/ghost/") in kinds
    assert ("temp_file", str(a.uploads_dir / "left.part")) in kinds
    fixed = a.check(fix=True)
    assert all(f.fixed for f in fixed if f.kind != "unfinished_job")
    assert a.check() == [] and a.blobs.list_keys("ghost/") == []


def test_open_store_selects_and_explains(tmp_path, cloud_env):
    class S:
        store_dir = tmp_path / "local"

    local = open_store(S(), environ={})
    assert type(local).__name__ == "LocalMapStore"
    local.close()
    with pytest.raises(ValueError, match="CLOUDVISION_DATABASE_URL"):
        open_store(S(), environ={"CLOUDVISION_STORE_BACKEND": "cloud"})
    with pytest.raises(ValueError, match="unknown backend 'nfs'"):
        open_store(S(), environ={"CLOUDVISION_STORE_BACKEND": "nfs"})
    cloud = open_store(S(), environ={**cloud_env, "CLOUDVISION_JOB_LEASE_S": "5"})
    try:
        assert type(cloud).__name__ == "CloudMapStore" and cloud.lease_s == 5.0
        assert cloud.cache_dir == (tmp_path / "local" / "cache").resolve()
    finally:
        cloud.close()
