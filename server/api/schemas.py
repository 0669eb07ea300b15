"""Wire schemas per resource (docs/api.md): errors, jobs, maps, localize."""
from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from cloudvision_vps.mapstore.store import JobRecord, MapRecord


# ----------------------------------------------------------------------------- errors
class ErrorDetail(BaseModel):
    code: str
    message: str
    request_id: str


class ErrorBody(BaseModel):
    error: ErrorDetail


# ----------------------------------------------------------------------------- jobs
class JobPublic(BaseModel):
    job_id: str
    kind: Literal["ingest"]
    map_id: str
    state: Literal["queued", "running", "succeeded", "failed"]
    progress: float = Field(ge=0, le=1)
    message: str
    created_at: float
    updated_at: float

    @classmethod
    def of(cls, job: JobRecord) -> "JobPublic":
        return cls(job_id=job.job_id, kind=job.kind, map_id=job.map_id, state=job.state,
                   progress=job.progress, message=job.message, created_at=job.created_at,
                   updated_at=job.updated_at)


# ----------------------------------------------------------------------------- maps
class Bounds(BaseModel):
    min: list[float]
    max: list[float]


class MapPublic(BaseModel):
    map_id: str
    name: str
    state: Literal["ingesting", "ready", "failed", "unhealthy"]
    created_at: float
    num_points: int
    num_images: int
    bounds: Bounds | None
    metadata: dict[str, Any]
    message: str

    @classmethod
    def of(cls, m: MapRecord) -> "MapPublic":
        bounds = None
        if m.bounds_min is not None and m.bounds_max is not None:
            bounds = Bounds(min=m.bounds_min, max=m.bounds_max)
        return cls(map_id=m.map_id, name=m.name, state=m.state, created_at=m.created_at,
                   num_points=m.num_points, num_images=m.num_images, bounds=bounds,
                   metadata=m.metadata, message=m.message)


class MapsPublic(BaseModel):
    maps: list[MapPublic]


class MapCreated(BaseModel):
    job: JobPublic
    map_id: str


# ----------------------------------------------------------------------------- localize
def _number(v: Any) -> Any:
    """JSON numbers only: no booleans (``true`` is not 1) and no numeric strings."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError("must be a JSON number")
    return v


def _finite_number(v: Any) -> float:
    v = _number(v)
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return float(v)


def _integer(v: Any) -> int:
    v = _number(v)
    if isinstance(v, float) and not (math.isfinite(v) and v.is_integer()):
        raise ValueError("must be an integer")
    return int(v)


Number = Annotated[float, BeforeValidator(_finite_number)]
Integer = Annotated[int, BeforeValidator(_integer)]


class CameraIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    model: str = Field(max_length=32)
    width: Integer = Field(gt=0, le=65535)
    height: Integer = Field(gt=0, le=65535)
    params: list[Number] = Field(max_length=16)


class Quaternion(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: Number
    y: Number
    z: Number
    w: Number


class PriorIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    translation: list[Number] = Field(min_length=3, max_length=3)
    rotation: Quaternion
    sigma_translation_m: Number = Field(gt=0)
    sigma_rotation_deg: Number = Field(gt=0)


class LocalizeOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    top_k: Annotated[int, Field(ge=1, le=50), BeforeValidator(_integer)] | None = Field(
        None, description="references retrieved")
    min_confidence: Annotated[Number, Field(ge=0, le=1)] | None = Field(
        None, description="accept a pose only if its confidence (the probability that it is "
                          "within 25 cm and 5 deg) is at least this; default: the server's "
                          "(trade recall for safety per request)")
    deadline_ms: Annotated[Number, Field(gt=0, le=600_000)] | None = Field(
        None, description="time budget of the query in the engine: no new alignment starts "
                          "after it, and the best pose so far is verified (or not_localized, "
                          "details.deadline_reached); default: the server's "
                          "(CLOUDVISION_ENGINE deadline_ms, none unless set)")
    preset: Literal["default", "fast", "wide_baseline"] | None = Field(
        None, description="the engine preset for this query (server/engine/config.py PRESETS: "
                          "fast tries fewer references and starting poses, wide_baseline more); "
                          "default: the server's")


class LocalizeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    camera: CameraIn
    timestamp: Number | None = None
    prior: PriorIn | None = None
    options: LocalizeOptions | None = None


class PoseOut(BaseModel):
    translation: list[float]
    rotation: Quaternion


class LocalizeResponse(BaseModel):
    status: Literal["localized", "not_localized"]
    request_id: str
    map_id: str
    timestamp: float | None
    T_map_cam: PoseOut | None
    covariance: list[float] | None = Field(
        description="row-major 6x6 over x, y, z, rot_x, rot_y, rot_z (left perturbation)")
    confidence: float
    references: list[str]
    num_points: int
    timings_ms: dict[str, float]
    message: str
    T_map_cam_alternative: PoseOut | None = Field(
        None, description="with a localized pose whose verdict was ambiguous (another place as well "
                          "supported: confidence <= 0.5, so only a request with min_confidence <= 0.5 "
                          "gets one), that other place's pose; else null")
