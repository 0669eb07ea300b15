"""Fixtures of the SDK tests: the fake app (until/besides the real server) and a toy map."""
from __future__ import annotations

import pytest

from cloudvision_vps.client import Client

from .asgi_sync import AppRunner, SyncASGITransport
from .fake_app import FakeState, create_fake_app

KEYS = {"r" * 16: "robot", "s" * 16: "scout", "a" * 16: "admin"}
ROBOT, SCOUT, ADMIN = "r" * 16, "s" * 16, "a" * 16


@pytest.fixture
def fake():
    """(state, runner) of a fresh fake app."""
    state = FakeState(keys=dict(KEYS))
    runner = AppRunner(create_fake_app(state)).start()
    yield state, runner
    runner.stop()


@pytest.fixture
def make_client(fake):
    """make_client(key) -> a blocking Client into the fake app (closed after the test)."""
    _, runner = fake
    clients = []

    def make(key: str = ADMIN, **kw) -> Client:
        kw.setdefault("backoff", 0.0)
        c = Client("http://testserver", key, transport=SyncASGITransport(runner), **kw)
        clients.append(c)
        return c

    yield make
    for c in clients:
        c.close()


@pytest.fixture(scope="session")
def toy_map_dir(tmp_path_factory):
    """A valid map folder (format v1) with 6 images."""
    from cloudvision_vps.mapstore.format import write_map
    from cloudvision_vps.mapstore.format.synthetic import make_toy_map

    return write_map(make_toy_map(num_points=200, num_images=6), tmp_path_factory.mktemp("m") / "toy")
