"""Jobs: poll an ingest job."""
from __future__ import annotations

from fastapi import APIRouter
from fastapi.concurrency import run_in_threadpool

from cloudvision_vps.mapstore.store import JobNotFound

from ...core.errors import ApiError
from ..deps import JobId, RobotKey, ServicesDep
from ..schemas import ErrorBody, JobPublic

router = APIRouter(tags=["jobs"])


@router.get("/jobs/{job_id}", response_model=JobPublic,
            responses={s: {"model": ErrorBody} for s in (401, 403, 404)}, summary="Get a job")
async def get_job(principal: RobotKey, job_id: JobId, services: ServicesDep) -> JobPublic:
    try:
        job = await run_in_threadpool(services.store.get_job, job_id)
    except JobNotFound:
        raise ApiError(404, "job_not_found", f"job {job_id} not found") from None
    return JobPublic.of(job)
