"""Fixtures of the scale-out tests: real PostgreSQL and moto S3 servers (scripts/services.sh),
a fresh database + bucket per test, uvicorn replicas sharing them."""
from __future__ import annotations

import json
import os
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from cloudvision_vps.localserver import free_port, start_process, stop_process

REPO = Path(__file__).resolve().parents[2]
SERVICES = REPO / "scripts" / "services.sh"
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(REPO / "tests"))

from server.fakes import API_KEYS, KEYS  # noqa: E402


def _parse_env(text: str) -> dict[str, str]:
    env = {}
    for line in text.splitlines():
        if line.startswith("export "):
            name, _, value = line[len("export "):].partition("=")
            env[name] = shlex.split(value)[0]
    return env


@pytest.fixture(scope="session")
def services(tmp_path_factory) -> dict[str, str]:
    """PostgreSQL + moto S3 on loopback for the whole session (stopped at the end)."""
    try:
        import boto3  # noqa: F401
        import moto.server  # noqa: F401
        import psycopg  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"cloud store packages missing ({exc}); pip install 'cloudvision-vps[cloud,dev]'")
    folder = tmp_path_factory.mktemp("services") / "run"
    proc = subprocess.run(["bash", str(SERVICES), "start", str(folder)], capture_output=True,
                          text=True, timeout=120)
    if proc.returncode == 3:
        pytest.skip("PostgreSQL binaries not found under /usr/lib/postgresql/*/bin: run "
                    "scripts/services.sh install")
    assert proc.returncode == 0, f"services.sh start failed:\n{proc.stderr[-3000:]}"
    env = _parse_env((folder / "env.sh").read_text())
    yield env
    subprocess.run(["bash", str(SERVICES), "stop", str(folder)], capture_output=True, timeout=60)


@pytest.fixture
def cloud_env(services, monkeypatch) -> dict[str, str]:
    """A fresh database and bucket for one test; the AWS_* variables set in this process."""
    import psycopg

    name = f"t_{secrets.token_hex(6)}"
    with psycopg.connect(services["CLOUDVISION_DATABASE_URL"], autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name}")
    base = services["CLOUDVISION_DATABASE_URL"].rsplit("/", 1)[0]
    env = {**services, "CLOUDVISION_DATABASE_URL": f"{base}/{name}",
           "CLOUDVISION_S3_BUCKET": name.replace("_", "-"), "CLOUDVISION_STORE_BACKEND": "cloud"}
    for k in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_DEFAULT_REGION"):
        monkeypatch.setenv(k, env[k])
    return env


def make_store(env: dict[str, str], cache: Path, lease_s: float = 30.0, **kw):
    from cloudvision_vps.mapstore.store.cloud import CloudMapStore, CloudStoreConfig

    config = CloudStoreConfig(
        database_url=env["CLOUDVISION_DATABASE_URL"], s3_bucket=env["CLOUDVISION_S3_BUCKET"],
        s3_endpoint_url=env["CLOUDVISION_S3_ENDPOINT_URL"], cache_dir=cache, job_lease_s=lease_s)
    return CloudMapStore(config, **kw)


def auth(role: str) -> dict:
    return {"Authorization": f"Bearer {KEYS[role]}"}


@dataclass
class Replica:
    name: str
    env: dict
    store_dir: Path
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 40.0, **extra_env) -> "Replica":
        env = {**os.environ, **self.env, "CLOUDVISION_STORE_DIR": str(self.store_dir),
               "CLOUDVISION_API_KEYS": json.dumps(API_KEYS), "OMP_NUM_THREADS": "1",
               "CLOUDVISION_MAX_UPLOAD_BYTES": "20000000", **extra_env}
        self.proc = start_process([sys.executable, str(HERE / "serve_replica.py"), str(self.port)],
                                  self.url, self.log_path, timeout, interval_s=0.1, env=env)
        return self

    @property
    def log_path(self) -> Path:
        return self.store_dir.parent / f"{self.name}.log"

    def tail(self) -> str:
        return self.log_path.read_text(errors="replace")[-3000:]

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        stop_process(self.proc)


@pytest.fixture
def replicas(cloud_env, tmp_path):
    """A factory of replicas sharing the test's database and bucket; all stopped at the end."""
    started: list[Replica] = []

    def make(name: str, **extra_env) -> Replica:
        r = Replica(name, {**cloud_env, **extra_env}, tmp_path / name / "store")
        r.store_dir.mkdir(parents=True, exist_ok=True)
        started.append(r)
        return r

    yield make
    for r in started:
        r.stop()
    shutil.rmtree(tmp_path, ignore_errors=True)


def wait_job(base: str, job_id: str, timeout: float = 30.0, states=("succeeded", "failed")):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        job = httpx.get(f"{base}/v1/jobs/{job_id}", headers=auth("robot"), timeout=10).json()
        if job["state"] in states:
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} not in {states} after {timeout}s: {job}")


@pytest.fixture(scope="session")
def toy_archive(tmp_path_factory) -> Path:
    """A small valid map archive (make_toy_map)."""
    from cloudvision_vps.mapstore.format import pack_map, write_map
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    folder = tmp_path_factory.mktemp("toy")
    write_map(make_toy_map(num_points=400, num_images=6), folder / "toy-map")
    return pack_map(folder / "toy-map", folder / "toy.zip")


def job_record(map_id: str, job_id: str):
    """A queued ingest job of ``map_id``."""
    import time

    from cloudvision_vps.mapstore.store import JobRecord

    now = time.time()
    return JobRecord(job_id, "ingest", map_id, "queued", 0.0, "queued", now, now, "")


def staging_with_toy_map(store, map_id: str, num_points: int = 400, num_images: int = 6) -> Path:
    """A staging folder of ``store`` holding a toy map and a stand-in prepared artefact."""
    from cloudvision_vps.mapstore.format import write_map
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    st = store.new_staging_dir(map_id)
    write_map(make_toy_map(num_points=num_points, num_images=num_images), st / "map")
    (st / "prepared").mkdir()
    (st / "prepared" / "arrays.npz").write_bytes(b"prepared bytes")
    return st
