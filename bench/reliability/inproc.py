"""The app in-process (``TestClient``, real engine) on a store folder, for the runs that
restart it many times or edit its store between starts."""
from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path

from .procs import API_KEYS, headers


@contextmanager
def app_on(store_dir: Path, **settings):
    """A started app (lifespan run: jobs resumed, maps preloaded) -> its ``TestClient``."""
    from fastapi.testclient import TestClient

    from cloudvision_vps.server.app import create_app
    from cloudvision_vps.server.core.settings import Settings

    s = Settings(store_dir=store_dir, api_keys=API_KEYS, engine={"num_threads": 1}, **settings)
    with TestClient(create_app(s), raise_server_exceptions=False) as c:
        yield c


def wait_settled(client, timeout: float = 30.0) -> list[dict]:
    """Maps once no job is active and no map ingesting (or the last list seen)."""
    from cloudvision_vps.mapstore.store import ACTIVE_JOB_STATES

    store = client.app.state.services.store
    t0 = time.monotonic()
    while True:
        maps = client.get("/v1/maps", headers=headers("robot")).json()["maps"]
        if not store.list_jobs(ACTIVE_JOB_STATES) and all(
                m["state"] != "ingesting" for m in maps):
            return maps
        if time.monotonic() - t0 > timeout:
            return maps
        time.sleep(0.05)


def ingest(client, archive: Path) -> tuple[str, str]:
    """Upload ``archive`` and wait for the job to end -> (map id, job id)."""
    r = client.post("/v1/maps", content=Path(archive).read_bytes(),
                    headers={**headers("scout"), "Content-Type": "application/zip"})
    if r.status_code != 202:
        raise RuntimeError(f"upload answered {r.status_code}: {r.text[:300]}")
    wait_settled(client)
    return r.json()["map_id"], r.json()["job"]["job_id"]
