"""Maps: upload (202 + ingest job), list, get, delete."""
from __future__ import annotations

import hashlib
import logging
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from cloudvision_vps.mapstore.store import MapConflict, MapNotFound

from ...core.errors import ApiError
from ...services.uploads import accept, check_idempotency_key, precheck_key
from ..deps import AdminKey, MapId, RobotKey, ScoutKey, ServicesDep
from ..pages import DEFAULT_LIMIT, Limit, MapsPage, PageToken, page
from ..schemas import ErrorBody, JobPublic, MapCreated, MapPublic

logger = logging.getLogger(__name__)
router = APIRouter(tags=["maps"])
_WRITE_CHUNK = 1 << 20
_ARCHIVE_TYPES = ("application/octet-stream", "application/zip")
_ERRORS = {s: {"model": ErrorBody} for s in (401, 403, 404, 409, 413, 415, 422)}

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "the map archive (format v1, see docs/map-format.md), streamed",
        "content": {t: {"schema": {"type": "string", "format": "binary"}} for t in _ARCHIVE_TYPES},
    }
}


def map_not_found(map_id: str) -> ApiError:
    return ApiError(404, "map_not_found", f"map {map_id} not found")


@router.post("/maps", status_code=202, response_model=MapCreated, openapi_extra=_UPLOAD_BODY,
             responses={**_ERRORS, 400: {"model": ErrorBody}},
             summary="Upload a map archive; answers with the ingest job")
async def create_map(
    request: Request, response: Response, principal: ScoutKey, services: ServicesDep,
    name: Annotated[str, Query(max_length=200, description="display name")] = "",
    idempotency_key: Annotated[str | None, Header(
        alias="Idempotency-Key", description="the same key and body again answer with the "
        "first request's map and job (24 h); another body with the key is a 409")] = None,
) -> MapCreated:
    ctype = request.headers.get("content-type", "application/octet-stream")
    if ctype.split(";")[0].strip().lower() not in _ARCHIVE_TYPES:
        raise ApiError(415, "unsupported_media_type",
                       f"send the archive as application/octet-stream, not {ctype}")
    limit = services.settings.max_upload_bytes
    declared = request.headers.get("content-length")
    if declared is not None:
        if not declared.isdigit():
            raise ApiError(400, "bad_request", "malformed Content-Length")
        if int(declared) > limit:
            raise ApiError(413, "payload_too_large",
                           f"upload of {declared} bytes exceeds the limit of {limit} bytes")
    key = check_idempotency_key(idempotency_key)
    precheck_key(services, principal.key_id, key, int(declared) if declared is not None else None)
    path = services.store.new_upload_path()
    size = 0
    digest = hashlib.sha256()
    try:
        with open(path, "wb") as f:
            buf = bytearray()
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise ApiError(413, "payload_too_large",
                                   f"upload exceeds the limit of {limit} bytes")
                buf += chunk
                digest.update(chunk)
                if len(buf) >= _WRITE_CHUNK:
                    await run_in_threadpool(f.write, bytes(buf))
                    buf.clear()
            if buf:
                await run_in_threadpool(f.write, bytes(buf))
        if size == 0:
            raise ApiError(400, "bad_request", "empty upload: send the map archive as the body")
    except ClientDisconnect:
        path.unlink(missing_ok=True)
        raise ApiError(400, "bad_request", "upload interrupted") from None
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    clean = "".join(c for c in name if c.isprintable()).strip() or "map"
    got = await run_in_threadpool(accept, services, principal.key_id, path, size,
                                  digest.hexdigest(), clean, key)
    if got.replayed:
        response.headers["Idempotent-Replayed"] = "true"
    logger.info("upload of %d bytes -> map %s, job %s (key %s%s)", size, got.map_id,
                got.job.job_id, principal.key_id, ", replayed" if got.replayed else "")
    return MapCreated(job=JobPublic.of(got.job), map_id=got.map_id)


@router.get("/maps", response_model=MapsPage, responses={s: _ERRORS[s] for s in (401, 403)} | {
    400: {"model": ErrorBody}}, summary="List maps, oldest first, a page at a time")
async def list_maps(principal: RobotKey, services: ServicesDep, limit: Limit = DEFAULT_LIMIT,
                    page_token: PageToken = None) -> MapsPage:
    records = await run_in_threadpool(services.store.list_maps)
    got, token = page(records, lambda m: (m.created_at, m.map_id), limit, page_token)
    return MapsPage(maps=[MapPublic.of(m) for m in got], next_page_token=token)


@router.get("/maps/{map_id}", response_model=MapPublic, responses=_ERRORS, summary="Get a map")
async def get_map(principal: RobotKey, map_id: MapId, services: ServicesDep) -> MapPublic:
    try:
        record = await run_in_threadpool(services.store.get_map, map_id)
    except MapNotFound:
        raise map_not_found(map_id) from None
    return MapPublic.of(record)


@router.delete("/maps/{map_id}", status_code=204, response_class=Response, responses=_ERRORS,
               summary="Delete a map (metadata first, then files)")
async def delete_map(principal: AdminKey, map_id: MapId, services: ServicesDep) -> Response:
    try:
        await run_in_threadpool(services.store.delete_map, map_id)
    except MapNotFound:
        raise map_not_found(map_id) from None
    except MapConflict as exc:
        raise ApiError(409, "conflict", str(exc)) from None
    services.cache.evict(map_id)
    logger.info("deleted map %s (key %s)", map_id, principal.key_id)
    return Response(status_code=204)
