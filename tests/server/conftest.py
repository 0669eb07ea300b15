"""Fixtures of the service tests: settings in a temp store, the app with the fake engine."""
from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from cloudvision_vps.server.app import create_app
from cloudvision_vps.server.core.settings import Settings

from .fakes import API_KEYS, KEYS, FakeEngine, make_archive


@pytest.fixture(scope="session")
def archive(tmp_path_factory):
    return make_archive(tmp_path_factory.mktemp("archives"))


@pytest.fixture
def settings(tmp_path):
    return Settings(store_dir=tmp_path / "store", api_keys=API_KEYS, max_upload_bytes=2_000_000,
                    max_inflight=2, localize_workers=2, max_image_bytes=200_000)


@pytest.fixture
def engine():
    return FakeEngine()


@pytest.fixture
def client(settings, engine):
    app = create_app(settings, engine_factory=lambda s: engine)
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


def auth(role: str | None) -> dict:
    return {"Authorization": f"Bearer {KEYS[role]}"} if role else {}


def wait_job(client, job_id: str, timeout: float = 10.0) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        job = client.get(f"/v1/jobs/{job_id}", headers=auth("robot")).json()
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} did not finish: {job}")


def upload(client, archive, role="scout", name="tiny") -> dict:
    r = client.post("/v1/maps", params={"name": name}, content=archive.read_bytes(),
                    headers={**auth(role), "Content-Type": "application/octet-stream"})
    assert r.status_code == 202, r.text
    return r.json()


@pytest.fixture
def ready_map(client, archive) -> str:
    created = upload(client, archive)
    job = wait_job(client, created["job"]["job_id"])
    assert job["state"] == "succeeded", job
    return created["map_id"]
