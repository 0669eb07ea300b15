"""Crash windows of the cloud store (real PostgreSQL + moto S3): one-transaction job+map
failure, maps left ingesting, a dead replica that had already published, staging leftovers,
and the bounded connection pool."""
from __future__ import annotations

import threading
import functools
import time

import pytest

from cloudvision_vps.mapstore.store import MapSummary
from cloudvision_vps.mapstore.store.cloud import JobLeased

from .conftest import job_record, make_store, staging_with_toy_map

SUMMARY = MapSummary(400, 6, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], {"source": "toy"})


_job = job_record
_staging = functools.partial(staging_with_toy_map, num_points=50, num_images=2)


@pytest.fixture
def store(cloud_env, tmp_path):
    s = make_store(cloud_env, tmp_path / "a", lease_s=1.0, start_heartbeat=False)
    yield s
    s.close()


def test_fail_job_and_map_and_orphans(store, cloud_env, tmp_path):
    store.create_map("r1", "toy", _job("r1", "j1"))
    store.publish_map("r1", _staging(store, "r1"), SUMMARY)
    store.fail_job_and_map("j1", "r1", "too late")  # a job never fails a ready map
    assert store.get_map("r1").state == "ready" and store.get_job("j1").state == "failed"
    store.create_map("m2", "toy", _job("m2", "j2"))
    store.fail_job_and_map("j2", "m2", "invalid map: x")
    assert (store.get_map("m2").state, store.get_map("m2").message) == ("failed",
                                                                        "invalid map: x")
    # a kill between the two writes of an older server: job failed, map still ingesting
    store.create_map("m3", "toy", _job("m3", "j3"))
    store.update_job("j3", state="failed", message="invalid map: y")
    store.create_map("m4", "toy", _job("m4", "j4"))  # active: left alone
    assert store.fail_orphan_maps("interrupted") == ["m3"]
    assert store.get_map("m3").message == "invalid map: y"
    assert store.get_map("m4").state == "ingesting"
    other = make_store(cloud_env, tmp_path / "b", lease_s=30.0, start_heartbeat=False)
    try:
        store.update_job("j4", state="running")  # leased by `store`
        store.renew_leases()
        with pytest.raises(JobLeased):
            other.fail_job_and_map("j4", "m4", "stolen")
        assert store.get_map("m4").state == "ingesting"
    finally:
        other.close()


def test_reaper_marks_a_published_job_succeeded(cloud_env, tmp_path):
    a = make_store(cloud_env, tmp_path / "a", lease_s=0.5, start_heartbeat=False)
    b = make_store(cloud_env, tmp_path / "b", lease_s=0.5, start_heartbeat=False)
    try:
        a.create_map("p1", "toy", _job("p1", "jp"))
        a.update_job("jp", state="running", progress=0.95)
        a.publish_map("p1", _staging(a, "p1"), SUMMARY)
        a.close()  # dies before marking the job succeeded
        time.sleep(0.8)
        assert b.reap_expired_jobs() == []
        assert b.get_job("jp").state == "succeeded" and b.get_map("p1").state == "ready"
        assert b.blobs.list_keys("p1/")  # its files stay
    finally:
        a.close()
        b.close()


def test_clear_staging(store):
    left = [store.new_staging_dir("m1"), store.new_staging_dir("m1")]
    keep = store.new_staging_dir("m12")
    assert store.clear_staging("m1") == 2
    assert not any(p.exists() for p in left) and keep.is_dir()
    assert not any(store.tmp_dir.iterdir())


def test_connections_are_pooled_across_threads(cloud_env, tmp_path):
    from cloudvision_vps.mapstore.store.cloud import CloudMapStore, CloudStoreConfig

    pytest.importorskip("psycopg_pool")
    config = CloudStoreConfig(
        database_url=cloud_env["CLOUDVISION_DATABASE_URL"],
        s3_bucket=cloud_env["CLOUDVISION_S3_BUCKET"],
        s3_endpoint_url=cloud_env["CLOUDVISION_S3_ENDPOINT_URL"], cache_dir=tmp_path / "c",
        db_pool_size=3)
    s = CloudMapStore(config, start_heartbeat=False)
    errors = []

    def work():
        try:
            for _ in range(5):
                s.list_maps()
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    try:
        threads = [threading.Thread(target=work) for _ in range(20)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert not errors, errors[:3]
        assert 1 <= s.db.open_connections <= 3
        with s.db.tx() as cur:
            cur.execute("SELECT count(*) AS n FROM pg_stat_activity WHERE datname = "
                        "current_database()")
            assert cur.fetchone()["n"] <= 3
    finally:
        s.close()
    with pytest.raises(ValueError, match="db_pool_size"):
        CloudStoreConfig(database_url="postgresql://x", s3_bucket="b", cache_dir=tmp_path,
                         db_pool_size=0)
