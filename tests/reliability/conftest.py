"""Fixtures of the reliability tests: the helpers of bench/reliability, map archives and a
real server (uvicorn subprocess on 127.0.0.1, real engine) with one ready map."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

from reliability import data, load, procs  # noqa: E402


@pytest.fixture(scope="session")
def archive(tmp_path_factory) -> Path:
    return data.make_archive(tmp_path_factory.mktemp("archives"))


@pytest.fixture(scope="session")
def query() -> tuple[bytes, dict]:
    return data.query()


@pytest.fixture(scope="module")
def server(tmp_path_factory, archive):
    """A real server (upload limit 5 MB) with one ready map: ``server.map_id``."""
    store = tmp_path_factory.mktemp("store")
    with procs.ServerProcess(store, env={"CLOUDVISION_MAX_UPLOAD_BYTES": "5000000"}) as srv:
        srv.map_id = load.upload_ready(srv.base_url, procs.KEYS["scout"], archive)
        yield srv
