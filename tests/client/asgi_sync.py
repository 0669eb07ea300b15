"""Running an ASGI app in-process for the SDK tests, lifespan included.

``httpx.ASGITransport`` is async-only; ``SyncASGITransport`` runs it on an event loop in a
background thread so the blocking ``Client`` can talk to the same app.
"""
from __future__ import annotations

import asyncio
import threading

import httpx


class AppRunner:
    """An event loop thread holding the app's lifespan open (start/stop like a server)."""

    def __init__(self, app):
        self.app = app
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._stop: asyncio.Event | None = None
        self._done = None

    def start(self) -> "AppRunner":
        self._thread.start()
        started = threading.Event()

        async def hold():
            self._stop = asyncio.Event()
            async with self.app.router.lifespan_context(self.app):
                started.set()
                await self._stop.wait()

        self._done = asyncio.run_coroutine_threadsafe(hold(), self.loop)
        while not started.wait(0.05):
            if self._done.done():
                self._done.result()  # raises the start-up error
        return self

    def call(self, coro, timeout: float = 60.0):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def stop(self) -> None:
        if self._stop is not None:
            self.loop.call_soon_threadsafe(self._stop.set)
            self._done.result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)
        self.loop.close()


class SyncASGITransport(httpx.BaseTransport):
    """A blocking transport into an app run by ``AppRunner``."""

    def __init__(self, runner: AppRunner):
        self.runner = runner
        self.inner = httpx.ASGITransport(runner.app)

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        body = request.read()
        headers = [(k, v) for k, v in request.headers.multi_items()
                   if k.lower() not in ("transfer-encoding", "content-length")]
        forwarded = httpx.Request(request.method, request.url, headers=headers, content=body)

        async def go():
            response = await self.inner.handle_async_request(forwarded)
            content = await response.aread()
            return response.status_code, response.headers, content

        status, rheaders, content = self.runner.call(go())
        rheaders = [(k, v) for k, v in rheaders.multi_items() if k.lower() != "content-encoding"]
        return httpx.Response(status, headers=rheaders, content=content, request=request)
