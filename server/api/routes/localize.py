"""Localize: one query image (+ camera, optional prior) against one map."""
from __future__ import annotations

import asyncio
import logging
import time

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser
from pydantic import ValidationError
from starlette.requests import ClientDisconnect

from cloudvision_vps.mapstore.store import MapConflict, MapNotFound

from ...core.errors import ApiError, request_id_of
from ...core.jsonlimits import loads_limited
from ...services.localize import InvalidQuery, PriorValues, Query, check_camera
from ...services.localize import check_image_header, make_query, response_body, run_query
from ...services.maps import MapUnhealthy
from ..deps import MapId, RobotKey, ServicesDep
from ..schemas import ErrorBody, LocalizeRequest, LocalizeResponse
from .maps import map_not_found

logger = logging.getLogger(__name__)
router = APIRouter(tags=["localize"])


def map_unhealthy(map_id: str, reason: str) -> ApiError:
    return ApiError(409, "map_unhealthy", f"map {map_id} is unhealthy: "
                    f"{reason or 'see the server log'}; repair its files and verify it again "
                    f"(POST /v1/maps/{map_id}/verify, admin), or delete it and upload it again")


_REQUEST_PART_LIMIT = 64 * 1024
# bounds of the request part (a camera, a prior and options nest 3 levels deep)
REQUEST_MAX_BYTES = 64 * 1024
REQUEST_MAX_DEPTH = 8


def _pydantic_message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(x) for x in err.get("loc", ()))
        parts.append(f"{loc}: {err.get('msg', 'invalid')}" if loc else err.get("msg", ""))
    return "; ".join(parts)


def parse_query(text: str | bytes) -> Query:
    """The ``request`` part (JSON) -> the service's Query; raises InvalidQuery (422)."""
    try:
        doc = loads_limited(text, REQUEST_MAX_BYTES, REQUEST_MAX_DEPTH, nonfinite=True)
    except ValueError as exc:
        raise InvalidQuery("invalid_input", f"request: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InvalidQuery("invalid_input", "request: must be a JSON object")
    camera_doc = doc.get("camera")
    try:
        req = LocalizeRequest.model_validate(doc)
    except ValidationError as exc:
        camera_only = all(str((e.get("loc") or ("",))[0]) == "camera" for e in exc.errors())
        code = "invalid_camera" if camera_only and isinstance(camera_doc, dict) else "invalid_input"
        raise InvalidQuery(code, f"request: {_pydantic_message(exc)}") from None
    prior = None
    if req.prior is not None:
        q = req.prior.rotation
        prior = PriorValues(req.prior.translation, (q.x, q.y, q.z, q.w),
                            req.prior.sigma_translation_m, req.prior.sigma_rotation_deg)
    options = req.options.model_dump(exclude_none=True) if req.options else {}
    return make_query(req.camera.model, req.camera.width, req.camera.height, req.camera.params,
                      prior=prior, options=options, timestamp=req.timestamp)

_MULTIPART_BODY = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object", "required": ["image", "request"],
            "properties": {
                "image": {"type": "string", "format": "binary",
                          "description": "the query image, JPEG or PNG"},
                "request": {"$ref": "#/components/schemas/LocalizeRequest",
                            "description": "JSON text (camera, timestamp, prior, options)"},
            },
        }, "encoding": {"request": {"contentType": "application/json"}}}},
    }
}


class _BodyTimer:
    """The pace a localize body must keep: all of it within ``timeout_s`` plus its size over
    ``min_rate`` bytes/s (a stalled or trickling body is cut with 408, and it holds no slot
    meanwhile: slots are taken once the body is in)."""

    def __init__(self, timeout_s: float, min_rate: float):
        self.start = time.monotonic()
        self.timeout_s = timeout_s
        self.min_rate = min_rate

    def left(self, received: int) -> float:
        return self.start + self.timeout_s + received / self.min_rate - time.monotonic()


def _too_slow(timer: _BodyTimer, received: int) -> ApiError:
    return ApiError(408, "request_timeout",
                    f"request body too slow: {received} bytes in "
                    f"{time.monotonic() - timer.start:.1f} s (send it within "
                    f"{timer.timeout_s:g} s + {int(timer.min_rate)} bytes/s)",
                    {"Connection": "close"})


async def _parse_form(request: Request, limit: int, timer: _BodyTimer):
    """The multipart body, refused (413) as soon as more than ``limit`` bytes arrive, also
    when no Content-Length was declared, and cut (408) when it arrives too slowly."""

    async def limited():
        size = 0
        chunks = request.stream().__aiter__()
        while True:
            try:
                chunk = await asyncio.wait_for(chunks.__anext__(), max(timer.left(size), 0.0))
            except StopAsyncIteration:
                return
            except asyncio.TimeoutError:
                raise _too_slow(timer, size) from None
            except ClientDisconnect:
                raise ApiError(400, "bad_request", "request body interrupted") from None
            size += len(chunk)
            if size > limit:
                raise ApiError(413, "payload_too_large", f"request body exceeds {limit} bytes",
                               {"Connection": "close"})
            yield chunk

    parser = MultiPartParser(request.headers, limited(), max_files=2, max_fields=2,
                             max_part_size=_REQUEST_PART_LIMIT)
    try:
        return await parser.parse()
    except MultiPartException as exc:
        if "maximum size" in exc.message:  # a form field (the request part) over the limit
            raise ApiError(413, "payload_too_large", f"request part exceeds "
                                                     f"{_REQUEST_PART_LIMIT} bytes") from None
        raise ApiError(400, "bad_request", f"malformed multipart body: {exc.message}") from None


async def _read_part(part, limit: int, what: str) -> bytes:
    if isinstance(part, UploadFile):
        if part.size is not None and part.size > limit:
            raise ApiError(413, "payload_too_large", f"{what} exceeds {limit} bytes")
        data = await part.read(limit + 1)
    else:
        data = part.encode("utf-8", "surrogatepass")
    if len(data) > limit:
        raise ApiError(413, "payload_too_large", f"{what} exceeds {limit} bytes")
    return data


def overloaded(s, what: str) -> ApiError:
    return ApiError(503, "overloaded", f"{what}; retry later",
                    {"Retry-After": str(s.retry_after_s)})


def _run_queued(enqueued: float, queue_timeout_s: float, *args):
    """``run_query`` in a worker, unless the request waited longer than its deadline for
    the worker (then its client has likely given up: answer 503 instead of working)."""
    if time.monotonic() - enqueued > queue_timeout_s:
        raise QueueTimeout
    return run_query(*args)


class QueueTimeout(Exception):
    pass


@router.post(
    "/maps/{map_id}/localize", response_model=LocalizeResponse, openapi_extra=_MULTIPART_BODY,
    responses={s: {"model": ErrorBody}
               for s in (400, 401, 403, 404, 408, 409, 413, 415, 422, 503)},
    summary="Localize a camera image in a map (200 also when not localized)",
)
async def localize(request: Request, principal: RobotKey, map_id: MapId,
                   services: ServicesDep) -> LocalizeResponse:
    try:
        return await _localize(request, map_id, services)
    except ApiError as exc:
        if exc.status in TARPIT_STATUSES and services.offenders is not None:
            client = request.client.host if request.client else ""
            delay = services.offenders.invalid((principal.key_id, client))
            if delay > 0:  # a repeat offender: its next bad request comes later
                services.metrics.tarpitted_total.inc()
                ticket = request.scope.get("state", {}).get("admission")
                if ticket is not None:  # waiting to refuse is not pending work
                    ticket.leave()
                await asyncio.sleep(delay)
        raise


#: the answers that say the client sent something wrong (not 401/403: auth; not 404/409: the
#: map's state; not 503: ours)
TARPIT_STATUSES = frozenset({400, 408, 413, 415, 422})


async def _localize(request: Request, map_id: str, services) -> LocalizeResponse:
    metrics = services.metrics
    s = services.settings
    ctype = request.headers.get("content-type", "")
    if not ctype.lower().startswith("multipart/form-data"):
        raise ApiError(415, "unsupported_media_type",
                       "send multipart/form-data with parts 'image' and 'request'")
    limit = s.max_image_bytes + _REQUEST_PART_LIMIT + 4096
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit:
        raise ApiError(413, "payload_too_large", "request body too large",
                       {"Connection": "close"})
    try:
        record = await run_in_threadpool(services.store.get_map, map_id)
    except MapNotFound:
        services.cache.evict(map_id)  # deleted through another replica: free its memory
        raise map_not_found(map_id) from None
    if record.state != "ready":
        services.cache.evict(map_id)
        if record.state == "unhealthy":
            raise map_unhealthy(map_id, record.message)
        raise ApiError(409, "conflict", f"map {map_id} is {record.state}, not ready")
    form = None
    slot = False
    decode_cost = 0
    try:
        form = await _parse_form(request, limit, _BodyTimer(s.localize_body_timeout_s,
                                                            s.localize_min_body_rate))
        ticket = request.scope.get("state", {}).get("admission")
        if ticket is not None:  # the body is in: admission stops counting it as arriving
            ticket.done()
        if "image" not in form or "request" not in form:
            raise InvalidQuery("invalid_input", "multipart body needs parts 'image' and "
                                                f"'request', got {sorted(form.keys())}")
        image = await _read_part(form["image"], s.max_image_bytes, "image")
        query = parse_query(await _read_part(form["request"], _REQUEST_PART_LIMIT, "request"))
        w, h = check_image_header(image, query.camera, s.max_image_pixels, s.min_image_side,
                                  s.max_image_aspect)
        check_camera(query.camera)
        # the body is in: only now a slot, and the decode memory the image will take
        if not services.limiter.try_acquire():
            metrics.localize_total.labels(map_id=map_id, outcome="overloaded").inc()
            raise overloaded(s, f"{s.max_inflight} localize requests in flight")
        slot = True
        cost = services.decode_budget.cost(w, h)
        if not services.decode_budget.try_acquire(cost):
            metrics.localize_total.labels(map_id=map_id, outcome="overloaded").inc()
            raise overloaded(s, "too many large images being decoded")
        decode_cost = cost
        loop = asyncio.get_running_loop()
        result, decode_ms, total_ms = await loop.run_in_executor(
            services.localize_pool, _run_queued, time.monotonic(), s.localize_queue_timeout_s,
            services.engine, services.cache.get, map_id, image, query)
    except InvalidQuery as exc:
        metrics.localize_total.labels(map_id=map_id, outcome="invalid").inc()
        raise ApiError(422, exc.code, str(exc)) from None
    except QueueTimeout:
        metrics.localize_total.labels(map_id=map_id, outcome="overloaded").inc()
        raise overloaded(s, f"waited more than {s.localize_queue_timeout_s:g} s for a "
                            "worker") from None
    except MapNotFound:
        raise map_not_found(map_id) from None
    except MapUnhealthy as exc:
        raise map_unhealthy(map_id, exc.reason) from None
    except MapConflict as exc:
        raise ApiError(409, "conflict", str(exc)) from None
    except ApiError as exc:
        if exc.status != 503:
            metrics.localize_total.labels(map_id=map_id, outcome="invalid").inc()
        raise
    except Exception:
        metrics.localize_total.labels(map_id=map_id, outcome="error").inc()
        raise
    finally:
        if slot:
            services.limiter.release()
        if decode_cost:
            services.decode_budget.release(decode_cost)
        if form is not None:
            await form.close()
    body = response_body(result, map_id=map_id, request_id=request_id_of(request),
                         timestamp=query.timestamp, decode_ms=decode_ms,
                         total_ms=total_ms)
    metrics.localize_total.labels(map_id=map_id, outcome=body["status"]).inc()
    metrics.observe_timings(body["timings_ms"])
    return LocalizeResponse.model_validate(body)


__all__ = ["router", "LocalizeRequest"]
