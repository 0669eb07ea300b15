"""One server replica for the scale-out tests: ``python tests/deploy/serve_replica.py PORT``.

The real app (``create_app``) with the real engine, the store chosen by ``open_store`` from
the CLOUDVISION_* environment (the tests set ``CLOUDVISION_STORE_BACKEND=cloud``) and the
browser viewer mounted. ``CV_TEST_PREPARE_DELAY_S`` makes every ingest sleep that long inside
the engine's ``prepare_map`` after touching ``CV_TEST_PREPARE_MARK`` (so a test can kill the
replica mid-ingest).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import uvicorn

from cloudvision_vps.mapstore.store.factory import open_store
from cloudvision_vps.server.app import create_app
from cloudvision_vps.server.core.settings import Settings
from cloudvision_vps.server.services import container
from cloudvision_vps.server.services.engine import real_engine_factory
from cloudvision_vps.server.viewer import router as viewer_router


class SlowPrepare:
    """The real engine with an optional pause inside ``prepare_map``."""

    def __init__(self, engine, delay_s: float, mark: str | None):
        self._engine, self._delay_s, self._mark = engine, delay_s, mark

    def __getattr__(self, name):
        return getattr(self._engine, name)

    def prepare_map(self, map_data, progress=None):
        prepared = self._engine.prepare_map(map_data, progress=progress)
        if self._mark:
            Path(self._mark).write_text(str(os.getpid()))
        time.sleep(self._delay_s)
        return prepared


def engine_factory(settings):
    engine = real_engine_factory(settings)
    delay = float(os.environ.get("CV_TEST_PREPARE_DELAY_S", "0") or 0)
    return SlowPrepare(engine, delay, os.environ.get("CV_TEST_PREPARE_MARK")) if delay else engine


def main(port: int) -> None:
    settings = Settings()
    if not hasattr(container, "open_store"):  # until Services.start calls open_store itself
        container.LocalMapStore = lambda root: open_store(settings)
    app = create_app(settings, engine_factory=engine_factory)
    if not any(getattr(r, "path", "").startswith("/viewer") for r in app.routes):
        app.include_router(viewer_router)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")


if __name__ == "__main__":
    main(int(sys.argv[1]))
