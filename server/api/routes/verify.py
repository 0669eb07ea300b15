"""Verify a map again (admin): after an operator repaired an unhealthy map's files, or to check
a ready map's files now. The answer is the map after verification: ``ready`` when every file
verifies and the prepared map loads (an unhealthy map is ready again), else ``unhealthy`` with
the reason."""
from __future__ import annotations

import logging

from fastapi import APIRouter
from fastapi.concurrency import run_in_threadpool

from cloudvision_vps.mapstore.store import MapConflict, MapNotFound

from ...core.errors import ApiError
from ..deps import AdminKey, MapId, ServicesDep
from ..schemas import ErrorBody, MapPublic

logger = logging.getLogger(__name__)
router = APIRouter(tags=["maps"])


@router.post("/maps/{map_id}/verify", response_model=MapPublic,
             responses={s: {"model": ErrorBody} for s in (401, 403, 404, 409)},
             summary="Verify a map's files again (admin); an unhealthy map that verifies is "
                     "ready again")
async def verify_map(principal: AdminKey, map_id: MapId, services: ServicesDep) -> MapPublic:
    try:
        record = await run_in_threadpool(services.cache.reverify, map_id)
    except MapNotFound:
        raise ApiError(404, "map_not_found", f"map {map_id} not found") from None
    except MapConflict as exc:
        raise ApiError(409, "conflict", str(exc)) from None
    logger.info("map %s verified again by key %s: %s %s", map_id, principal.key_id,
                record.state, record.message)
    return MapPublic.of(record)
