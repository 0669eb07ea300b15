"""Localize: one query image (+ camera, optional prior) against one map."""
from __future__ import annotations

import asyncio
import logging

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser

from cloudvision_vps.mapstore.store import MapConflict, MapNotFound

from ...core.errors import ApiError, request_id_of
from ...services.localize import InvalidQuery, check_image_header, parse_query, response_body
from ...services.localize import run_query
from ...services.maps import MapUnhealthy
from ..deps import MapId, RobotKey, ServicesDep
from ..schemas import ErrorBody, LocalizeRequest, LocalizeResponse
from .maps import map_not_found

logger = logging.getLogger(__name__)
router = APIRouter(tags=["localize"])


def map_unhealthy(map_id: str, reason: str) -> ApiError:
    return ApiError(409, "map_unhealthy", f"map {map_id} is unhealthy: "
                    f"{reason or 'see the server log'}; delete it and upload it again")
_REQUEST_PART_LIMIT = 64 * 1024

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


async def _parse_form(request: Request, limit: int):
    """The multipart body, refused (413) as soon as more than ``limit`` bytes arrive, also
    when no Content-Length was declared."""

    async def limited():
        size = 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > limit:
                raise ApiError(413, "payload_too_large", f"request body exceeds {limit} bytes")
            yield chunk

    parser = MultiPartParser(request.headers, limited(), max_files=2, max_fields=2,
                             max_part_size=_REQUEST_PART_LIMIT)
    try:
        return await parser.parse()
    except MultiPartException as exc:
        raise ApiError(400, "bad_request", f"malformed multipart body: {exc.message}") from None


async def _read_part(part, limit: int, what: str) -> bytes:
    if isinstance(part, UploadFile):
        if part.size is not None and part.size > limit:
            raise ApiError(413, "payload_too_large", f"{what} exceeds {limit} bytes")
        data = await part.read(limit + 1)
    else:
        data = part.encode("utf-8")
    if len(data) > limit:
        raise ApiError(413, "payload_too_large", f"{what} exceeds {limit} bytes")
    return data


@router.post(
    "/maps/{map_id}/localize", response_model=LocalizeResponse, openapi_extra=_MULTIPART_BODY,
    responses={s: {"model": ErrorBody} for s in (400, 401, 403, 404, 409, 413, 415, 422, 503)},
    summary="Localize a camera image in a map (200 also when not localized)",
)
async def localize(request: Request, principal: RobotKey, map_id: MapId,
                   services: ServicesDep) -> LocalizeResponse:
    metrics = services.metrics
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
    ctype = request.headers.get("content-type", "")
    if not ctype.lower().startswith("multipart/form-data"):
        raise ApiError(415, "unsupported_media_type",
                       "send multipart/form-data with parts 'image' and 'request'")
    s = services.settings
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > s.max_image_bytes + _REQUEST_PART_LIMIT + 4096:
        raise ApiError(413, "payload_too_large", "request body too large")
    if not services.limiter.try_acquire():
        metrics.localize_total.labels(map_id=map_id, outcome="overloaded").inc()
        raise ApiError(503, "overloaded", f"{s.max_inflight} localize requests in flight; "
                       "retry later", {"Retry-After": str(s.retry_after_s)})
    form = None
    try:
        form = await _parse_form(request, s.max_image_bytes + _REQUEST_PART_LIMIT + 4096)
        if "image" not in form or "request" not in form:
            raise InvalidQuery("invalid_input", "multipart body needs parts 'image' and "
                                                f"'request', got {sorted(form.keys())}")
        image = await _read_part(form["image"], s.max_image_bytes, "image")
        query = parse_query(await _read_part(form["request"], _REQUEST_PART_LIMIT, "request"))
        check_image_header(image, query.camera, s.max_image_pixels)
        loop = asyncio.get_running_loop()
        result, decode_ms, total_ms = await loop.run_in_executor(
            services.localize_pool, run_query, services.engine, services.cache.get, map_id,
            image, query)
    except InvalidQuery as exc:
        metrics.localize_total.labels(map_id=map_id, outcome="invalid").inc()
        raise ApiError(422, exc.code, str(exc)) from None
    except MapNotFound:
        raise map_not_found(map_id) from None
    except MapUnhealthy as exc:
        raise map_unhealthy(map_id, exc.reason) from None
    except MapConflict as exc:
        raise ApiError(409, "conflict", str(exc)) from None
    except ApiError:
        metrics.localize_total.labels(map_id=map_id, outcome="invalid").inc()
        raise
    except Exception:
        metrics.localize_total.labels(map_id=map_id, outcome="error").inc()
        raise
    finally:
        services.limiter.release()
        if form is not None:
            await form.close()
    body = response_body(result, map_id=map_id, request_id=request_id_of(request),
                         timestamp=query.request.timestamp, decode_ms=decode_ms,
                         total_ms=total_ms)
    metrics.localize_total.labels(map_id=map_id, outcome=body["status"]).inc()
    metrics.observe_timings(body["timings_ms"])
    return LocalizeResponse.model_validate(body)


__all__ = ["router", "LocalizeRequest"]
