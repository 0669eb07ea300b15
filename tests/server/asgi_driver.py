"""A minimal in-process ASGI driver: the app's lifespan and raw requests on one event loop,
without an HTTP client in between (thousands of requests per test stay cheap)."""
from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass


@dataclass
class Answer:
    status: int
    headers: dict[str, str]
    body: bytes

    def json(self):
        return json.loads(self.body)


class AsgiDriver:
    def __init__(self, app):
        self.app = app
        self.loop = asyncio.new_event_loop()
        self._lifespan = None
        self._to_app: asyncio.Queue | None = None
        self._from_app: asyncio.Queue | None = None

    # ----------------------------------------------------------------- lifespan
    def start(self) -> "AsgiDriver":
        self.loop.run_until_complete(self._start())
        return self

    async def _start(self):
        self._to_app, self._from_app = asyncio.Queue(), asyncio.Queue()
        scope = {"type": "lifespan", "asgi": {"version": "3.0"}, "state": {}}
        self._lifespan = asyncio.ensure_future(
            self.app(scope, self._to_app.get, self._from_app.put))
        await self._to_app.put({"type": "lifespan.startup"})
        msg = await self._from_app.get()
        if msg["type"] != "lifespan.startup.complete":
            raise RuntimeError(f"app did not start: {msg}")

    def stop(self) -> None:
        async def _stop():
            await self._to_app.put({"type": "lifespan.shutdown"})
            await self._from_app.get()
            await self._lifespan

        self.loop.run_until_complete(_stop())
        self.loop.close()

    # ----------------------------------------------------------------- requests
    def request(self, method: str, path: str, headers: dict[str, str] | None = None,
                body: bytes = b"", chunk: int = 65536) -> Answer:
        return self.loop.run_until_complete(self.arequest(method, path, headers, body, chunk))

    def run(self, coro):
        return self.loop.run_until_complete(coro)

    async def arequest(self, method: str, path: str, headers: dict[str, str] | None = None,
                       body: bytes = b"", chunk: int = 65536, stall_after: int | None = None,
                       received: list | None = None) -> Answer:
        """One request; ``stall_after``: send that many chunks, then nothing more (the
        client stalls until the app answers); ``received`` collects each chunk the app read."""
        return await self._request(method, path, headers or {}, body, chunk, stall_after,
                                   received)

    async def _request(self, method, path, headers, body, chunk, stall_after=None,
                       received=None) -> Answer:
        path, _, query = path.partition("?")
        raw_headers = [(k.lower().encode("latin-1"), v.encode("latin-1"))
                       for k, v in headers.items()]
        raw_headers.append((b"content-length", str(len(body)).encode()))
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
                 "method": method, "scheme": "http", "path": path, "raw_path": path.encode(),
                 "query_string": query.encode(), "root_path": "", "headers": raw_headers,
                 "client": ("127.0.0.1", 1234), "server": ("testserver", 80), "state": {}}
        pieces = [body[i:i + chunk] for i in range(0, len(body), chunk)] or [b""]
        sent = iter(range(len(pieces)))
        out = {"status": None, "headers": {}, "body": bytearray()}
        done = asyncio.Event()

        async def receive():
            i = next(sent, None)
            if i is not None and stall_after is not None and i >= stall_after:
                i = None  # stalled: nothing more until the answer
            if i is not None and received is not None:
                received.append(len(pieces[i]))
            if i is None:
                await done.wait()
                return {"type": "http.disconnect"}
            return {"type": "http.request", "body": pieces[i], "more_body": i < len(pieces) - 1}

        async def send(message):
            if message["type"] == "http.response.start":
                out["status"] = message["status"]
                out["headers"] = {k.decode("latin-1").lower(): v.decode("latin-1")
                                  for k, v in message.get("headers", ())}
            elif message["type"] == "http.response.body":
                out["body"] += message.get("body", b"")
                if not message.get("more_body"):
                    done.set()

        await self.app(scope, receive, send)
        done.set()
        if out["status"] is None:
            raise AssertionError(f"{method} {path}: the app answered nothing")
        return Answer(out["status"], out["headers"], bytes(out["body"]))


def multipart(parts: list[tuple[str, str | None, str | None, bytes]],
              boundary: str = "cvboundary7MA4YWxk") -> tuple[bytes, str]:
    """(name, filename or None, content type or None, data) parts -> (body, content type)."""
    out = bytearray()
    for name, filename, ctype, data in parts:
        out += f"--{boundary}\r\n".encode()
        disp = f'Content-Disposition: form-data; name="{name}"'
        if filename is not None:
            disp += f'; filename="{filename}"'
        out += disp.encode() + b"\r\n"
        if ctype is not None:
            out += f"Content-Type: {ctype}\r\n".encode()
        out += b"\r\n" + data + b"\r\n"
    out += f"--{boundary}--\r\n".encode()
    return bytes(out), f"multipart/form-data; boundary={boundary}"
