"""Routes of the viewer: the static page and the BEV endpoint (same auth as GET /v1/maps)."""
from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from importlib import resources
from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import RedirectResponse, Response

from cloudvision_vps.mapstore.format import MapFormatError
from cloudvision_vps.mapstore.store import MAP_SUBDIR, MapConflict, MapNotFound

from ..api.deps import MapId, RobotKey, ServicesDep
from ..api.schemas import ErrorBody
from ..core.errors import ApiError
from ..api.routes.localize import map_unhealthy
from ..services.maps import MapUnhealthy
from ..services.redact import public_reason
from .bev import MAX_POINTS_LIMIT, bev_of_map

logger = logging.getLogger(__name__)
router = APIRouter(prefix="/viewer", tags=["viewer"])

# the page's files: name -> media type (nothing else is served)
_FILES = {"index.html": "text/html; charset=utf-8",
          "viewer.js": "text/javascript; charset=utf-8",
          "viewer.css": "text/css; charset=utf-8"}
_CSP = ("default-src 'self'; img-src 'self' blob: data:; style-src 'self'; script-src 'self'; "
        "connect-src 'self'; frame-ancestors 'none'")
_BEV_CACHE_SIZE = 8
_bev_cache: OrderedDict[tuple, dict] = OrderedDict()
_bev_lock = threading.Lock()


def _static(name: str) -> Response:
    data = resources.files(__package__).joinpath(name).read_bytes()
    return Response(data, media_type=_FILES[name],
                    headers={"Content-Security-Policy": _CSP, "Cache-Control": "no-cache",
                             "X-Content-Type-Options": "nosniff"})


@router.get("", include_in_schema=False)
async def viewer_root() -> RedirectResponse:
    return RedirectResponse("/viewer/", status_code=307)


@router.get("/", include_in_schema=False)
async def viewer_page() -> Response:
    return _static("index.html")


@router.get("/static/{name}", include_in_schema=False)
async def viewer_file(name: str) -> Response:
    if name not in _FILES:
        raise ApiError(404, "not_found", "no such viewer file")
    return _static(name)


def _bev(services, map_id: str, max_points: int) -> dict:
    """The BEV of a ready map whose files verify (as localize: an unhealthy map is refused,
    and one not loaded yet has its files checked before they are read)."""
    record = services.store.get_map(map_id)
    if record.state == "unhealthy":
        raise MapUnhealthy(map_id, record.message or "see the server log")
    if record.state != "ready":
        raise MapConflict(f"map {map_id} is {record.state}, not ready")
    services.cache.ensure_verified(map_id, record.updated_at)
    key = (map_id, record.updated_at, max_points)
    with _bev_lock:
        if key in _bev_cache:
            _bev_cache.move_to_end(key)
            return _bev_cache[key]
    folder = services.store.map_folder(map_id) / MAP_SUBDIR
    doc = bev_of_map(folder, map_id, max_points)
    with _bev_lock:
        _bev_cache[key] = doc
        while len(_bev_cache) > _BEV_CACHE_SIZE:
            _bev_cache.popitem(last=False)
    return doc


@router.get("/api/maps/{map_id}/bev", summary="Bird's-eye view of a map (viewer)",
            responses={s: {"model": ErrorBody} for s in (401, 403, 404, 409, 422, 503)})
async def map_bev(
    principal: RobotKey, map_id: MapId, services: ServicesDep,
    max_points: Annotated[int, Query(ge=1, le=MAX_POINTS_LIMIT)] = 5000,
) -> dict:
    try:
        return await run_in_threadpool(_bev, services, map_id, max_points)
    except MapNotFound:
        raise ApiError(404, "map_not_found", f"map {map_id} not found") from None
    except MapUnhealthy as exc:
        raise map_unhealthy(map_id, exc.reason) from None
    except MapConflict as exc:
        raise ApiError(409, "conflict", str(exc)) from None
    except MapFormatError as exc:  # its stored files are damaged
        raise ApiError(409, "map_unhealthy", f"map {map_id}: {public_reason(str(exc))}") \
            from None
