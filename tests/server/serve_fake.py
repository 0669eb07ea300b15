"""Run the real app under uvicorn with the fake engine (for the end-to-end test):
``python tests/server/serve_fake.py PORT``; settings come from CLOUDVISION_* variables."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import uvicorn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cloudvision_vps.server.app import create_app  # noqa: E402
from cloudvision_vps.server.core.settings import Settings  # noqa: E402
from server.fakes import FakeEngine  # noqa: E402

if __name__ == "__main__":
    from cloudvision_vps.server.core.protocol import UVICORN_HTTP

    # FAKE_FAIL_LOCALIZE=1: every localize raises inside the engine (a 500)
    engine = FakeEngine(fail_localize=os.environ.get("FAKE_FAIL_LOCALIZE") == "1")
    app = create_app(Settings(), engine_factory=lambda s: engine)
    uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[1]), log_level="warning",
                http=UVICORN_HTTP)
