"""Probes: liveness, readiness, Prometheus metrics (open, no key). With ``serve --workers N``
each answers for the process that got the connection (``pid`` and ``role`` in /readyz)."""
from __future__ import annotations

import os

from fastapi import APIRouter, Request, Response

from ...core.errors import ApiError
from ...core.metrics import CONTENT_TYPE_LATEST
from ..schemas import ErrorBody

router = APIRouter(tags=["probes"])


@router.get("/healthz", summary="Liveness")
async def healthz() -> dict:
    return {"status": "ok"}


@router.get("/readyz", summary="Readiness: models and maps loaded",
            responses={503: {"model": ErrorBody}})
async def readyz(request: Request) -> dict:
    services = request.app.state.services
    if not services.ready:
        raise ApiError(503, "not_ready", f"not ready: {services.not_ready_reason}",
                       {"Retry-After": "5"})
    return {"status": "ready", "loaded_maps": len(services.cache.loaded_ids),
            "pid": os.getpid(), "role": services.role}


@router.get("/metrics", summary="Prometheus metrics", response_class=Response,
            responses={200: {"content": {"text/plain": {}}}})
async def metrics(request: Request) -> Response:
    return Response(request.app.state.services.metrics.render(), media_type=CONTENT_TYPE_LATEST)
