"""Wire schemas per resource (docs/api.md): errors, jobs, maps, localize."""
from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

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
def _finite(v: float, what: str) -> float:
    if not math.isfinite(v):
        raise ValueError(f"{what} must be finite")
    return v


class CameraIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    model: str
    width: int = Field(gt=0, le=65535)
    height: int = Field(gt=0, le=65535)
    params: list[float] = Field(max_length=16)


class Quaternion(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float
    y: float
    z: float
    w: float

    @field_validator("x", "y", "z", "w")
    @classmethod
    def _fin(cls, v: float) -> float:
        return _finite(v, "quaternion component")


class PriorIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    translation: list[float] = Field(min_length=3, max_length=3)
    rotation: Quaternion
    sigma_translation_m: float = Field(gt=0)
    sigma_rotation_deg: float = Field(gt=0)

    @field_validator("translation")
    @classmethod
    def _fin(cls, v: list[float]) -> list[float]:
        return [_finite(x, "prior translation") for x in v]

    @field_validator("sigma_translation_m", "sigma_rotation_deg")
    @classmethod
    def _fin_sigma(cls, v: float) -> float:
        return _finite(v, "prior sigma")


class LocalizeOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    top_k: int | None = Field(None, ge=1, le=50, description="references retrieved")


class LocalizeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    camera: CameraIn
    timestamp: float | None = None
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
