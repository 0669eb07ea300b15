"""The server process of the benchmark: the real app (``create_app``, settings from the
``CLOUDVISION_*`` environment) on a listening socket handed over by the parent:

    python bench/perf/serve_app.py FD [--memo]      (started by server.BenchServer)

Why not ``uvicorn --fd``: uvicorn opens a handed-over descriptor as an AF_UNIX socket, so
asyncio never sets TCP_NODELAY on the accepted TCP connections, and every keep-alive
response then waits for the client's delayed ACK (~40 ms per request on Linux loopback,
measured: a trivial GET takes 45 ms with ``--fd`` and 0.4 ms with ``--port``). Here the
socket object keeps its real family (AF_INET), as with ``cloudvision serve --port``.

``--memo``: a memoising engine: the first request for an image runs the real engine, later
requests for the same decoded pixels return the stored result at once, so the remaining
time is everything a request costs except the engine (HTTP, multipart, checks, decode, JSON).
"""
from __future__ import annotations

import argparse
import hashlib
import socket
import threading


class MemoEngine:
    """The real engine; ``localize`` answers repeated images from a cache."""

    def __init__(self, inner):
        self.inner = inner
        self.cache: dict = {}
        self.lock = threading.Lock()

    def prepare_map(self, map_data, progress=None):
        return self.inner.prepare_map(map_data, progress=progress)

    def load_prepared(self, folder):
        return self.inner.load_prepared(folder)

    def prepared_nbytes(self, prepared, folder):
        return self.inner.prepared_nbytes(prepared, folder)

    def localize(self, prepared, image_rgb, camera, prior=None, options=None):
        key = (id(prepared), hashlib.blake2b(image_rgb.data, digest_size=16).hexdigest())
        with self.lock:
            hit = self.cache.get(key)
        if hit is not None:
            return hit
        res = self.inner.localize(prepared, image_rgb, camera, prior=prior, options=options)
        with self.lock:
            self.cache[key] = res
        return res


def main() -> int:
    import uvicorn

    from cloudvision_vps.server.app import create_app
    from cloudvision_vps.server.core.settings import Settings
    from cloudvision_vps.server.services.engine import real_engine_factory

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fd", type=int)
    ap.add_argument("--memo", action="store_true")
    ap.add_argument("--log-level", default="warning")
    args = ap.parse_args()
    sock = socket.socket(fileno=args.fd)  # family and type detected from the descriptor
    if args.memo:
        app = create_app(Settings(), engine_factory=lambda s: MemoEngine(real_engine_factory(s)))
    else:
        app = create_app(Settings())
    config = uvicorn.Config(app, log_level=args.log_level, access_log=False)
    uvicorn.Server(config).run(sockets=[sock])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
