"""Resumable map uploads: parts with a final commit (headers as in tus: ``Upload-Length``,
``Upload-Offset``).

1. ``POST /v1/uploads`` with ``Upload-Length: <bytes>`` -> 201, ``upload_id``, ``Location``.
2. ``PATCH /v1/uploads/{id}`` with ``Upload-Offset: <offset>`` and the next bytes as the body
   (any number of requests, any sizes) -> 204 with the new ``Upload-Offset``. A wrong offset
   is a 409 that carries the right one. Bytes that arrived before a broken connection are
   kept: ``GET /v1/uploads/{id}`` tells the offset to resume from.
3. ``POST /v1/uploads/{id}/commit`` (``Idempotency-Key`` honoured, optional ``sha256`` of the
   whole archive checked) -> 202 with the ingest job, as ``POST /v1/maps``; a repeated commit
   of the same upload answers the same.
``DELETE /v1/uploads/{id}`` abandons one. Sessions expire 24 h after their creation.
"""
from __future__ import annotations

import logging
import os
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel
from starlette.requests import ClientDisconnect

from ...core.errors import ApiError
from ...services.uploads import KEEP_S, accept, check_idempotency_key, file_sha256, uploads_of
from ..deps import ScoutKey, ServicesDep
from ..schemas import ErrorBody, JobPublic, MapCreated

logger = logging.getLogger(__name__)
router = APIRouter(tags=["uploads"])
_WRITE_CHUNK = 1 << 20
_PART_TYPES = ("application/offset+octet-stream", "application/octet-stream")
_ERR = {s: {"model": ErrorBody} for s in (400, 401, 403, 404, 409, 413, 415, 422)}
_OFFSET = {"Upload-Offset": {"description": "bytes of the upload received so far",
                             "schema": {"type": "integer"}}}


class UploadPublic(BaseModel):
    upload_id: str
    offset: int
    length: int
    expires_at: float
    committed: bool
    map_id: str | None = None
    job_id: str | None = None


def _public(store_uploads, s) -> UploadPublic:
    return UploadPublic(upload_id=s.upload_id, offset=store_uploads.offset(s), length=s.length,
                        expires_at=s.created_at + KEEP_S, committed=bool(s.map_id),
                        map_id=s.map_id or None, job_id=s.job_id or None)


def _int_header(value: str | None, name: str) -> int:
    if value is None or not value.isdigit():
        raise ApiError(400, "bad_request", f"{name} must be a non-negative integer")
    return int(value)


@router.post("/uploads", status_code=201, response_model=UploadPublic, responses=_ERR,
             summary="Start a resumable map upload")
async def create_upload(
    response: Response, principal: ScoutKey, services: ServicesDep,
    upload_length: Annotated[str | None, Header(alias="Upload-Length",
                                                description="size of the whole archive (bytes)")] = None,
    name: Annotated[str, Query(max_length=200, description="display name of the map")] = "",
) -> UploadPublic:
    length = _int_header(upload_length, "Upload-Length")
    limit = services.settings.max_upload_bytes
    if length == 0:
        raise ApiError(400, "bad_request", "Upload-Length is 0: a map archive is not empty")
    if length > limit:
        raise ApiError(413, "payload_too_large", f"upload of {length} bytes exceeds the limit "
                                                 f"of {limit} bytes")
    clean = "".join(c for c in name if c.isprintable()).strip() or "map"
    sessions = uploads_of(services)[1]
    s = await run_in_threadpool(sessions.create, principal.key_id, length, clean)
    response.headers["Location"] = f"/v1/uploads/{s.upload_id}"
    response.headers["Upload-Offset"] = "0"
    logger.info("upload %s started: %d bytes (key %s)", s.upload_id, length, principal.key_id)
    return _public(sessions, s)


@router.get("/uploads/{upload_id}", response_model=UploadPublic,
            responses={**_ERR, 200: {"headers": _OFFSET}}, summary="Where an upload stands")
async def get_upload(upload_id: str, response: Response, principal: ScoutKey,
                     services: ServicesDep) -> UploadPublic:
    sessions = uploads_of(services)[1]
    s = sessions.get(upload_id, principal.key_id)
    out = _public(sessions, s)
    response.headers["Upload-Offset"] = str(out.offset)
    response.headers["Cache-Control"] = "no-store"
    return out


@router.patch("/uploads/{upload_id}", status_code=204, response_class=Response,
              responses={**_ERR, 204: {"headers": _OFFSET}},
              openapi_extra={"requestBody": {"required": True, "description": "the next bytes",
                                             "content": {t: {"schema": {"type": "string", "format": "binary"}}
                                                         for t in _PART_TYPES}}},
              summary="Append the next bytes of an upload at Upload-Offset")
async def append_upload(
    upload_id: str, request: Request, principal: ScoutKey, services: ServicesDep,
    upload_offset: Annotated[str | None, Header(alias="Upload-Offset",
                                                description="the upload's current offset")] = None,
) -> Response:
    ctype = request.headers.get("content-type", "application/offset+octet-stream")
    if ctype.split(";")[0].strip().lower() not in _PART_TYPES:
        raise ApiError(415, "unsupported_media_type",
                       f"send the bytes as application/offset+octet-stream, not {ctype}")
    sessions = uploads_of(services)[1]
    s = sessions.get(upload_id, principal.key_id)
    if s.map_id:
        raise ApiError(409, "conflict", "the upload is committed")
    offset = _int_header(upload_offset, "Upload-Offset")
    sessions.acquire(upload_id)
    try:
        current = sessions.offset(s)
        if offset != current:
            raise ApiError(409, "offset_mismatch", f"the upload is at offset {current}, not {offset}",
                           {"Upload-Offset": str(current)})
        size = current
        with open(sessions.part_path(upload_id), "ab") as f:
            buf = bytearray()
            try:
                async for chunk in request.stream():
                    if size + len(buf) + len(chunk) > s.length:
                        raise ApiError(413, "payload_too_large",
                                       f"the part goes past Upload-Length {s.length}")
                    buf += chunk
                    if len(buf) >= _WRITE_CHUNK:
                        await run_in_threadpool(f.write, bytes(buf))
                        size += len(buf)
                        buf.clear()
            except ClientDisconnect:
                pass  # keep what arrived: the client resumes from the new offset
            finally:
                if buf:  # what arrived before an error or a broken connection is kept
                    await run_in_threadpool(f.write, bytes(buf))
                    size += len(buf)
                f.flush()
                os.fsync(f.fileno())
    finally:
        sessions.release(upload_id)
    return Response(status_code=204, headers={"Upload-Offset": str(size)})


@router.post("/uploads/{upload_id}/commit", status_code=202, response_model=MapCreated,
             responses=_ERR, summary="Finish an upload: the map archive is checked and ingested")
async def commit_upload(
    upload_id: str, response: Response, principal: ScoutKey, services: ServicesDep,
    sha256: Annotated[str | None, Query(pattern="^[0-9a-fA-F]{64}$",
                                        description="SHA-256 of the whole archive, checked")] = None,
    idempotency_key: Annotated[str | None, Header(
        alias="Idempotency-Key", description="as for POST /v1/maps")] = None,
) -> MapCreated:
    key = check_idempotency_key(idempotency_key)
    idem, sessions = uploads_of(services)
    s = sessions.get(upload_id, principal.key_id)
    if s.map_id:  # committed before (the answer was lost): the same answer
        response.headers["Idempotent-Replayed"] = "true"
        job = await run_in_threadpool(services.store.get_job, s.job_id)
        return MapCreated(job=JobPublic.of(job), map_id=s.map_id)
    if key is not None:
        known = idem.get(principal.key_id, key)
        if known is not None and not known.job_id:
            raise ApiError(409, "idempotency_key_in_use", "a request with this Idempotency-Key "
                           "is being accepted; retry", {"Retry-After": "1"})
    sessions.acquire(upload_id)
    try:
        have = sessions.offset(s)
        if have != s.length:
            raise ApiError(409, "upload_incomplete", f"the upload has {have} of {s.length} bytes",
                           {"Upload-Offset": str(have)})
        part = sessions.part_path(upload_id)
        digest = await run_in_threadpool(file_sha256, part)
        if sha256 is not None and digest != sha256.lower():
            raise ApiError(422, "checksum_mismatch", "the uploaded bytes do not have the given "
                           "sha256: delete the upload and send it again")
        path = services.store.new_upload_path()
        os.replace(part, path)  # the job's upload from here on
        try:
            got = await run_in_threadpool(accept, services, principal.key_id, path, s.length,
                                          digest, s.name, key)
        except ApiError:
            sessions.delete(upload_id)  # refused: the bytes are gone with it
            raise
        s.map_id, s.job_id = got.map_id, got.job.job_id
        await run_in_threadpool(sessions.save, s)
    finally:
        sessions.release(upload_id)
    if got.replayed:
        response.headers["Idempotent-Replayed"] = "true"
    logger.info("upload %s committed -> map %s, job %s (key %s)", upload_id, got.map_id,
                got.job.job_id, principal.key_id)
    return MapCreated(job=JobPublic.of(got.job), map_id=got.map_id)


@router.delete("/uploads/{upload_id}", status_code=204, response_class=Response, responses=_ERR,
               summary="Abandon an upload")
async def delete_upload(upload_id: str, principal: ScoutKey, services: ServicesDep) -> Response:
    sessions = uploads_of(services)[1]
    sessions.get(upload_id, principal.key_id)
    sessions.delete(upload_id)
    return Response(status_code=204)
