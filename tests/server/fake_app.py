"""An app factory with the fake engine, for ``cloudvision serve --app server.fake_app:create_app``
(worker processes import it: put ``tests/`` on PYTHONPATH). ``FAKE_PREPARE_S`` makes every
ingest take that long, so a test can kill the process running it."""
from __future__ import annotations

import os
import time

from cloudvision_vps.server.app import create_app as _create_app

from .fakes import FakeEngine


class SlowFakeEngine(FakeEngine):
    def prepare_map(self, map_data, progress=None):
        time.sleep(float(os.environ.get("FAKE_PREPARE_S", "0")))
        return super().prepare_map(map_data, progress)


def create_app():
    return _create_app(engine_factory=lambda settings: SlowFakeEngine())
