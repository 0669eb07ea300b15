"""Request ids and access logs.

``RequestIdMiddleware`` (pure ASGI, so it also covers streamed bodies) takes a well-formed
incoming ``X-Request-ID`` or makes one, stores it in ``request.state.request_id`` and adds it
to every response, with ``X-Worker`` (the PID of the server process that answered, useful
with ``serve --workers N``). The access log line names method, path, status and duration, never headers
(so never API keys).
"""
from __future__ import annotations

import logging
import os
import re
import time
import uuid

logger = logging.getLogger("cloudvision_vps.server.access")
_SAFE_ID = re.compile(r"[A-Za-z0-9._:-]{1,128}")


def new_request_id() -> str:
    return uuid.uuid4().hex


class RequestIdMiddleware:
    def __init__(self, app):
        self.app = app
        self.worker = str(os.getpid()).encode()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        incoming = ""
        for name, value in scope.get("headers", ()):
            if name == b"x-request-id":
                incoming = value.decode("latin-1")
                break
        rid = incoming if _SAFE_ID.fullmatch(incoming) else new_request_id()
        scope.setdefault("state", {})["request_id"] = rid
        start = time.perf_counter()
        status = {"code": 500}

        async def send_with_id(message):
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                headers = [(k, v) for k, v in message.get("headers", ())
                           if k.lower() != b"x-request-id"]
                headers.append((b"x-request-id", rid.encode("latin-1")))
                headers.append((b"x-worker", self.worker))
                message = {**message, "headers": headers}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            logger.info("%s %s %d %.1fms rid=%s", scope.get("method"), scope.get("path"),
                        status["code"], 1e3 * (time.perf_counter() - start), rid)
