"""Service behaviour beyond single requests: ingest states, readiness, metrics, 500s."""
from __future__ import annotations

import json
import threading

from .conftest import auth, upload, wait_job
from .fakes import CAMERA, query_image
from .test_bad_input import assert_error, localize


def test_job_states_and_conflicts_while_ingesting(client, archive, engine):
    engine.prepare_gate = threading.Event()
    created = upload(client, archive)
    map_id, job_id = created["map_id"], created["job"]["job_id"]
    assert created["job"]["kind"] == "ingest" and created["job"]["map_id"] == map_id
    for _ in range(200):
        job = client.get(f"/v1/jobs/{job_id}", headers=auth("robot")).json()
        if job["progress"] >= 0.2:
            break
        threading.Event().wait(0.01)
    assert job["state"] == "running" and 0 < job["progress"] < 1
    m = client.get(f"/v1/maps/{map_id}", headers=auth("robot")).json()
    assert m["state"] == "ingesting" and m["bounds"] is None
    assert_error(client.delete(f"/v1/maps/{map_id}", headers=auth("admin")), 409, "conflict")
    assert_error(localize(client, map_id, query_image(), {"camera": CAMERA.to_dict()}),
                 409, "conflict")
    store = client.app.state.services.store
    assert not (store.maps_dir / map_id).exists()  # nothing published before the end
    engine.prepare_gate.set()
    job = wait_job(client, job_id)
    assert job["state"] == "succeeded" and job["progress"] == 1.0
    m = client.get(f"/v1/maps/{map_id}", headers=auth("robot")).json()
    assert m["state"] == "ready" and m["num_images"] == 3 and m["num_points"] == 50
    assert (store.maps_dir / map_id / "prepared" / "fake.json").is_file()
    assert (store.maps_dir / map_id / "map" / "manifest.json").is_file()


def test_engine_error_is_500_json_with_request_id(client, ready_map, engine):
    engine.fail_localize = True
    r = localize(client, ready_map, query_image(), {"camera": CAMERA.to_dict()})
    assert_error(r, 500, "internal")
    assert "engine bug" not in r.text
    assert client.app.state.services.limiter.current == 0
    assert 'outcome="error"' in client.get("/metrics").text


def test_readyz_503_until_started(client):
    services = client.app.state.services
    services.ready, services.not_ready_reason = False, "loading maps"
    r = client.get("/readyz")
    assert_error(r, 503, "not_ready")
    assert "loading maps" in r.json()["error"]["message"]
    services.ready = True
    assert client.get("/readyz").status_code == 200


def test_metrics_by_map_and_loaded_maps(client, ready_map):
    for value in (5, 0):
        assert localize(client, ready_map, query_image(value=value),
                        {"camera": CAMERA.to_dict()}).status_code == 200
    text = client.get("/metrics").text
    assert f'cloudvision_localize_requests_total{{map_id="{ready_map}",outcome="localized"}} 1.0' \
        in text
    assert f'map_id="{ready_map}",outcome="not_localized"' in text
    assert 'cloudvision_localize_stage_seconds_count{stage="decode"} 2.0' in text
    assert "cloudvision_loaded_maps 1.0" in text
    assert 'cloudvision_ingest_jobs_total{state="succeeded"} 1.0' in text


def test_request_id_echo_and_generation(client):
    r = client.get("/healthz", headers={"X-Request-ID": "abc-123"})
    assert r.headers["X-Request-ID"] == "abc-123"
    r = client.get("/healthz", headers={"X-Request-ID": "bad id with spaces\t"})
    assert r.headers["X-Request-ID"] != "bad id with spaces\t" and len(r.headers["X-Request-ID"]) == 32


def test_two_apps_in_one_process_keep_separate_metrics(settings, engine, tmp_path):
    from cloudvision_vps.server.app import create_app

    a = create_app(settings, engine_factory=lambda s: engine)
    b = create_app(settings.model_copy(update={"store_dir": tmp_path / "b"}),
                   engine_factory=lambda s: engine)
    assert a.state.services.metrics.registry is not b.state.services.metrics.registry


def test_localize_request_part_as_file(client, ready_map):
    r = client.post(f"/v1/maps/{ready_map}/localize", headers=auth("robot"), files={
        "image": ("q.png", query_image(), "image/png"),
        "request": ("request.json", json.dumps({"camera": CAMERA.to_dict()}), "application/json"),
    })
    assert r.status_code == 200, r.text
