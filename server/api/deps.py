"""Dependencies of the routes, as ``Annotated`` aliases. All are ``async`` (cheap, never
blocking): a plain ``def`` dependency would cost a thread hop per request."""
from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request

from cloudvision_vps.mapstore.store import is_valid_id

from ..core.auth import Principal
from ..core.errors import ApiError
from ..services.container import Services


async def get_services(request: Request) -> Services:
    services: Services = request.app.state.services
    if services.store is None:
        raise ApiError(503, "not_ready", f"service not ready: {services.not_ready_reason}")
    return services


ServicesDep = Annotated[Services, Depends(get_services)]


def _presented_key(request: Request) -> str | None:
    auth = request.headers.get("authorization")
    if auth:
        scheme, _, value = auth.partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            return value.strip()
    key = request.headers.get("x-api-key")
    return key.strip() if key else None


def require_role(role: str):
    async def dependency(request: Request) -> Principal:
        services: Services = request.app.state.services
        principal = services.keyring.authenticate(_presented_key(request))
        if principal is None:
            raise ApiError(401, "unauthorized", "missing or unknown API key",
                           {"WWW-Authenticate": "Bearer"})
        if not principal.has(role):
            raise ApiError(403, "forbidden", f"this endpoint needs the {role} role; "
                                             f"the key has {principal.role}")
        request.state.principal = principal
        return principal

    return dependency


RobotKey = Annotated[Principal, Depends(require_role("robot"))]
ScoutKey = Annotated[Principal, Depends(require_role("scout"))]
AdminKey = Annotated[Principal, Depends(require_role("admin"))]


async def valid_map_id(map_id: Annotated[str, Path(description="map id")]) -> str:
    if not is_valid_id(map_id):
        raise ApiError(404, "map_not_found", "map not found")  # never echo or touch the fs
    return map_id


async def valid_job_id(job_id: Annotated[str, Path(description="job id")]) -> str:
    if not is_valid_id(job_id):
        raise ApiError(404, "job_not_found", "job not found")
    return job_id


MapId = Annotated[str, Depends(valid_map_id)]
JobId = Annotated[str, Depends(valid_job_id)]
