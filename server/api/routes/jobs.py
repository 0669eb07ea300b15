"""Jobs: list ingest jobs, poll one."""
from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool

from cloudvision_vps.mapstore.store import JobNotFound

from ...core.errors import ApiError
from ..deps import JobId, RobotKey, ServicesDep
from ..pages import DEFAULT_LIMIT, JobsPage, Limit, PageToken, page
from ..schemas import ErrorBody, JobPublic

router = APIRouter(tags=["jobs"])
JobState = Literal["queued", "running", "succeeded", "failed"]


@router.get("/jobs", response_model=JobsPage,
            responses={s: {"model": ErrorBody} for s in (400, 401, 403)},
            summary="List jobs, oldest first, a page at a time")
async def list_jobs(
    principal: RobotKey, services: ServicesDep, limit: Limit = DEFAULT_LIMIT,
    page_token: PageToken = None,
    state: Annotated[list[JobState] | None, Query(description="only jobs in these states "
                                                  "(repeat the parameter for several)")] = None,
    map_id: Annotated[str | None, Query(max_length=64, description="only this map's jobs")] = None,
) -> JobsPage:
    jobs = await run_in_threadpool(services.store.list_jobs, tuple(state) if state else None)
    if map_id is not None:
        jobs = [j for j in jobs if j.map_id == map_id]
    got, token = page(jobs, lambda j: (j.created_at, j.job_id), limit, page_token)
    return JobsPage(jobs=[JobPublic.of(j) for j in got], next_page_token=token)


@router.get("/jobs/{job_id}", response_model=JobPublic,
            responses={s: {"model": ErrorBody} for s in (401, 403, 404)}, summary="Get a job")
async def get_job(principal: RobotKey, job_id: JobId, services: ServicesDep) -> JobPublic:
    try:
        job = await run_in_threadpool(services.store.get_job, job_id)
    except JobNotFound:
        raise ApiError(404, "job_not_found", f"job {job_id} not found") from None
    return JobPublic.of(job)
