"""Entry point of the servers the reliability runs start:

    python bench/reliability/serve.py PORT [--localize-delay-ms MS] [--prepare-delay-s S]

The real app (``create_app``) with the real engine (``CLOUDVISION_ENGINE`` options), served
by uvicorn on 127.0.0.1 only; settings come from the ``CLOUDVISION_*`` environment. The
optional delays wrap the engine to give it a known capacity (overload runs) or a long ingest
(crash runs); everything else is the production path. Logs go to stderr at DEBUG level so
the runs can check what the server logs (never API keys).
"""
from __future__ import annotations

import argparse
import logging
import time


class DelayedEngine:
    """The real engine, with a fixed sleep added to ``localize`` and spread over
    ``prepare_map`` (in steps that report progress, so a kill can land anywhere)."""

    def __init__(self, inner, localize_delay_s: float, prepare_delay_s: float):
        self.inner = inner
        self.localize_delay_s = localize_delay_s
        self.prepare_delay_s = prepare_delay_s

    def prepare_map(self, map_data, progress=None):
        steps = 10
        for i in range(steps):
            time.sleep(self.prepare_delay_s / steps)
            if progress:
                progress(i, 2 * steps)
        return self.inner.prepare_map(map_data, progress=progress)

    def load_prepared(self, folder):
        return self.inner.load_prepared(folder)

    def prepared_nbytes(self, prepared, folder):
        return self.inner.prepared_nbytes(prepared, folder)

    def localize(self, prepared, image_rgb, camera, prior=None, options=None):
        time.sleep(self.localize_delay_s)
        return self.inner.localize(prepared, image_rgb, camera, prior=prior, options=options)


def main() -> None:
    import uvicorn

    from cloudvision_vps.server.app import create_app
    from cloudvision_vps.server.core.settings import Settings
    from cloudvision_vps.server.services.engine import real_engine_factory

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("port", type=int)
    p.add_argument("--localize-delay-ms", type=float, default=0.0)
    p.add_argument("--prepare-delay-s", type=float, default=0.0)
    args = p.parse_args()
    logging.basicConfig(level=logging.DEBUG, format="%(levelname)s %(name)s: %(message)s")

    def factory(settings):
        engine = real_engine_factory(settings)
        if args.localize_delay_ms or args.prepare_delay_s:
            engine = DelayedEngine(engine, args.localize_delay_ms / 1e3, args.prepare_delay_s)
        return engine

    app = create_app(Settings(), engine_factory=factory)
    from cloudvision_vps.server.core.protocol import UVICORN_HTTP

    uvicorn.run(app, host="127.0.0.1", port=args.port, log_config=None, log_level="debug",
                server_header=False, http=UVICORN_HTTP)


if __name__ == "__main__":
    main()
