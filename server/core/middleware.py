"""Pure ASGI middlewares of the app (outermost first: ``RequestIdMiddleware`` in
``core.logging``, then these two).

- ``AdmissionMiddleware``: a localize request is refused (503 ``overloaded`` + ``Retry-After``)
  before anything else is done for it (no auth, no body, no thread hop) when every processing
  slot is taken or about to be (requests admitted a moment ago whose bodies are arriving), or
  ``max_pending`` localize requests are already inside the app (reading their bodies, waiting
  or running). The refusal closes the connection, its body unread.
- ``CatchAllMiddleware``: an exception no handler turned into an answer becomes the JSON 500
  body *here*, so it is not re-raised to the server, which would reset the keep-alive
  connection (Starlette's ``ServerErrorMiddleware`` answers and then re-raises).
"""
from __future__ import annotations

import json
import logging
import re

from cloudvision_vps.mapstore.store import is_valid_id

logger = logging.getLogger(__name__)
_LOCALIZE = re.compile(r"/v1/maps/([^/]+)/localize/?")


def _error_body(scope, code: str, message: str) -> tuple[bytes, str]:
    rid = scope.get("state", {}).get("request_id", "")
    return json.dumps({"error": {"code": code, "message": message, "request_id": rid}}).encode(), rid


async def send_error(scope, send, status: int, code: str, message: str,
                     headers: dict | None = None) -> None:
    body, rid = _error_body(scope, code, message)
    raw = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
           (b"x-request-id", rid.encode("latin-1"))]
    raw += [(k.lower().encode("latin-1"), str(v).encode("latin-1"))
            for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


class CatchAllMiddleware:
    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception:
            rid = scope.get("state", {}).get("request_id", "")
            logger.exception("unhandled error (request %s)", rid)
            if started:  # half an answer is out: only closing the connection can end it
                raise
            await send_error(scope, send, 500, "internal", "internal server error")


class _Ticket:
    """One admitted localize request: *pending* (counted against ``max_pending``) until it
    ends or only waits to send a delayed refusal (``leave``), and *young* while admitted less
    than ``young_s`` ago with its body not yet in. Young requests count against the slots at
    admission (each is about to want one), so a burst is refused at the door instead of after
    its body; a body still arriving after ``young_s`` stops counting (a stalled client cannot
    lock others out; the body timeout ends it)."""

    __slots__ = ("owner", "young", "timer", "inside")

    def __init__(self, owner: "AdmissionMiddleware", young_s: float):
        import asyncio

        self.owner = owner
        self.young = True
        self.inside = True
        owner.young += 1
        owner.pending += 1
        owner.services.metrics.pending.set(owner.pending)
        self.timer = asyncio.get_running_loop().call_later(young_s, self.done)

    def done(self) -> None:
        """The body is in (or the request ended, or it is no longer young); idempotent."""
        if self.young:
            self.young = False
            self.owner.young -= 1
            self.timer.cancel()

    def leave(self) -> None:
        """The request no longer counts as pending (it ended, or it only waits to send a
        delayed refusal: ``core.offenders``); idempotent."""
        self.done()
        if self.inside:
            self.inside = False
            self.owner.pending -= 1
            self.owner.services.metrics.pending.set(self.owner.pending)


class AdmissionMiddleware:
    """See the module docstring. ``services`` is the app's ``Services`` (its ``limiter`` and
    ``settings`` exist once the app started; before, requests pass to the not-ready 503).
    A request is refused when every slot is held; or when at least half of them are held and
    the slots held plus the young admitted requests (``_Ticket``) reach ``max_inflight`` (only
    then could those young ones find no slot once their bodies are in: with free slots, clients
    whose requests are refused on their content, e.g. huge images, must not shut others out);
    or when ``max_pending`` requests are inside. The route calls
    ``scope["state"]["admission"].done()`` once its body is in."""

    YOUNG_S = 0.5

    def __init__(self, app, services):
        self.app = app
        self.services = services
        self.pending = 0
        self.young = 0

    def _refusal(self, limiter, max_pending: int) -> str | None:
        busy = limiter.current
        if busy >= limiter.limit or (busy >= limiter.limit // 2
                                     and busy + self.young >= limiter.limit):
            return f"{limiter.limit} localize requests in flight; retry later"
        if self.pending >= max_pending:
            return f"{max_pending} localize requests pending; retry later"
        return None

    async def __call__(self, scope, receive, send):
        limiter = self.services.limiter
        if scope["type"] != "http" or limiter is None or scope.get("method") != "POST":
            await self.app(scope, receive, send)
            return
        m = _LOCALIZE.fullmatch(scope.get("path", ""))
        if m is None:
            await self.app(scope, receive, send)
            return
        s = self.services.settings
        reason = self._refusal(limiter, s.max_pending)
        if reason is not None:
            self._count_refusal(m.group(1))
            await send_error(scope, send, 503, "overloaded", reason,
                             {"Retry-After": s.retry_after_s, "Connection": "close"})
            return
        ticket = _Ticket(self, self.YOUNG_S)
        scope.setdefault("state", {})["admission"] = ticket
        try:
            await self.app(scope, receive, send)
        finally:
            ticket.leave()

    def _count_refusal(self, raw_id: str) -> None:
        cache = self.services.cache
        known = cache is not None and is_valid_id(raw_id) and cache.is_loaded(raw_id)
        self.services.metrics.localize_total.labels(
            map_id=raw_id if known else "other", outcome="overloaded").inc()
