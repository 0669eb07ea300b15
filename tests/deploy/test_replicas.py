"""Two uvicorn replicas (real app, real engine) sharing one PostgreSQL and one S3 (moto)."""
from __future__ import annotations

import json
import re
import time

import httpx
import pytest

from .conftest import auth, wait_job

pytestmark = pytest.mark.timeout(120)


def _upload(base: str, archive, name: str = "toy") -> dict:
    r = httpx.post(f"{base}/v1/maps", params={"name": name}, content=archive.read_bytes(),
                   headers={**auth("scout"), "Content-Type": "application/octet-stream"},
                   timeout=30)
    assert r.status_code == 202, r.text
    return r.json()


def _query():
    """The toy map's first database image and its camera (as the API's JSON)."""
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    im = make_toy_map(num_points=400, num_images=6).images[0]
    cam = {"model": im.camera.model, "width": im.camera.width, "height": im.camera.height,
           "params": [float(p) for p in im.camera.params]}
    return im.data, cam


def _localize(base: str, map_id: str) -> httpx.Response:
    image, cam = _query()
    return httpx.post(f"{base}/v1/maps/{map_id}/localize", headers=auth("robot"),
                      files={"image": ("q.png", image, "image/png")},
                      data={"request": json.dumps({"camera": cam})}, timeout=60)


def _objects(env: dict, prefix: str) -> list[str]:
    import boto3

    s3 = boto3.client("s3", endpoint_url=env["CLOUDVISION_S3_ENDPOINT_URL"],
                      region_name="us-east-1")
    out = s3.list_objects_v2(Bucket=env["CLOUDVISION_S3_BUCKET"], Prefix=prefix)
    return [o["Key"] for o in out.get("Contents", [])]


def _metric(text: str, name: str, **labels) -> float | None:
    for line in text.splitlines():
        if not line.startswith(name):
            continue
        m = re.match(r"^([a-zA-Z_:][\w:]*)(\{[^}]*\})?\s+(\S+)$", line)
        if not m or m.group(1) != name:
            continue
        got = dict(re.findall(r'(\w+)="([^"]*)"', m.group(2) or ""))
        if all(got.get(k) == v for k, v in labels.items()):
            return float(m.group(3))
    return None


def test_map_uploaded_on_a_serves_on_b_and_delete_on_a_is_seen_by_b(replicas, cloud_env,
                                                                    toy_archive):
    a = replicas("a").start()
    b = replicas("b").start()
    created = _upload(a.url, toy_archive)
    map_id = created["map_id"]
    job = wait_job(b.url, created["job"]["job_id"])  # jobs live in PostgreSQL: B sees A's
    assert job["state"] == "succeeded", job
    listed = httpx.get(f"{b.url}/v1/maps", headers=auth("robot")).json()["maps"]
    assert [(m["map_id"], m["state"]) for m in listed] == [(map_id, "ready")]
    assert _objects(cloud_env, f"{map_id}/"), "published files must be in the bucket"
    assert not list((b.store_dir / "cache" / "maps").glob(f"{map_id}/*")), \
        "B has not used the map yet"

    r = _localize(b.url, map_id)  # B downloads the map from S3, verifies it, loads it
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["map_id"] == map_id and body["status"] in ("localized", "not_localized")
    cached = list((b.store_dir / "cache" / "maps").glob(f"{map_id}/*/map/manifest.json"))
    assert len(cached) == 1

    metrics = httpx.get(f"{b.url}/metrics").text
    assert _metric(metrics, "cloudvision_loaded_maps") == 1.0
    assert _metric(metrics, "cloudvision_localize_requests_total", map_id=map_id,
                   outcome=body["status"]) == 1.0
    assert _metric(metrics, "cloudvision_localize_inflight") == 0.0
    stages = set(re.findall(r'cloudvision_localize_stage_seconds_count\{stage="([^"]+)"\}',
                            metrics))
    assert {"decode", "total"} <= stages, stages
    assert len(stages) >= 3, f"engine stages missing from the histogram: {stages}"

    r = httpx.delete(f"{a.url}/v1/maps/{map_id}", headers=auth("admin"))
    assert r.status_code == 204, r.text
    assert httpx.get(f"{b.url}/v1/maps/{map_id}", headers=auth("robot")).status_code == 404
    assert _localize(b.url, map_id).status_code == 404
    assert httpx.get(f"{b.url}/v1/maps", headers=auth("robot")).json()["maps"] == []
    assert _objects(cloud_env, f"{map_id}/") == []


def test_replica_killed_mid_ingest_leaves_no_partial_map(replicas, cloud_env, toy_archive,
                                                         tmp_path):
    mark = tmp_path / "prepare-started"
    lease = {"CLOUDVISION_JOB_LEASE_S": "1.5"}
    a = replicas("a", **lease).start(CV_TEST_PREPARE_DELAY_S="60", CV_TEST_PREPARE_MARK=str(mark))
    b = replicas("b", **lease).start()
    created = _upload(a.url, toy_archive)
    map_id, job_id = created["map_id"], created["job"]["job_id"]
    t0 = time.monotonic()
    while not mark.exists():
        assert time.monotonic() - t0 < 30, a.tail()
        time.sleep(0.05)
    assert httpx.get(f"{b.url}/v1/jobs/{job_id}", headers=auth("robot")).json()["state"] \
        == "running"
    a.kill()  # SIGKILL inside the engine's prepare step

    job = wait_job(b.url, job_id, timeout=20)  # B reaps the job once A's lease runs out
    assert job["state"] == "failed" and "lease" in job["message"], job
    record = httpx.get(f"{b.url}/v1/maps/{map_id}", headers=auth("robot")).json()
    assert record["state"] == "failed", record
    assert _localize(b.url, map_id).status_code == 409
    assert _objects(cloud_env, f"{map_id}/") == []

    a.stop()
    a.start()  # the restarted replica starts cleanly and ingests again
    again = _upload(a.url, toy_archive, name="again")
    assert wait_job(b.url, again["job"]["job_id"])["state"] == "succeeded"
    assert _localize(b.url, again["map_id"]).status_code == 200
    states = {m["map_id"]: m["state"] for m in
              httpx.get(f"{a.url}/v1/maps", headers=auth("robot")).json()["maps"]}
    assert states == {map_id: "failed", again["map_id"]: "ready"}
