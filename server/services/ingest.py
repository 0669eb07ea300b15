"""Ingest jobs: uploaded archive -> validated map -> prepared artefacts -> published map.

Jobs run in a bounded thread pool, never on the event loop. Their state lives in the store
(SQLite), so after a restart ``resume_unfinished`` takes over what a killed server left:

- a job whose map is already ``ready`` (killed after publishing) is just marked succeeded;
- a job whose upload is still there is re-run from the start, in a fresh staging folder (the
  killed run's staging folder is removed first);
- a job whose upload is gone is failed with a reason, its map with it (one transaction);
- an ``ingesting`` map with no active job (killed between a job's end and its map's) is failed.

The upload is deleted only after the job's end is written, and every failure reason is
stripped of server paths (any robot key can read it).
"""
from __future__ import annotations

import logging
import shutil
import threading
import time
import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from cloudvision_vps.mapstore.store import (
    MAP_SUBDIR,
    PREPARED_SUBDIR,
    JobNotFound,
    JobRecord,
    MapNotFound,
    MapStore,
    MapSummary,
    StoreError,
)

from .engine import Engine
from .integrity import write_prepared_checksums
from .redact import public_reason

logger = logging.getLogger(__name__)
_PROGRESS_WRITE_INTERVAL_S = 0.5


def new_id() -> str:
    return uuid.uuid4().hex


class IngestService:
    def __init__(self, store: MapStore, engine: Engine, workers: int, max_unpacked_bytes: int,
                 metrics=None, runs_jobs: Callable[[], bool] | None = None):
        self.store = store
        # False in a process that only records jobs: the leader of the store runs them
        # (services.leader); None: this process runs every job it accepts
        self.runs_jobs = runs_jobs
        self.engine = engine
        self.max_unpacked_bytes = int(max_unpacked_bytes)
        self.metrics = metrics
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="ingest")
        self._futures: dict[str, Future] = {}
        self._taken: set[str] = set()  # ids of the jobs queued in this process
        self._lock = threading.Lock()

    # ---------------------------------------------------------------- submitting
    def submit(self, upload: Path, name: str) -> JobRecord:
        """Record a new map (ingesting) and its job, and queue the job. ``upload`` becomes
        the job's: it is deleted when the job ends."""
        map_id, now = new_id(), time.time()
        job = JobRecord(job_id=new_id(), kind="ingest", map_id=map_id, state="queued",
                        progress=0.0, message="queued", created_at=now, updated_at=now,
                        source=str(upload))
        self.store.create_map(map_id, name, job)
        if self.runs_jobs is None or self.runs_jobs():
            self._queue(job)
        return self.store.get_job(job.job_id)

    def _queue(self, job: JobRecord) -> bool:
        """Queue ``job`` here unless this process already took it -> True when queued now (a
        poll's stale 'queued' row of a job that just ended here must not run it again)."""
        with self._lock:
            if job.job_id in self._taken:
                return False
            self._taken.add(job.job_id)
            self._futures[job.job_id] = self._pool.submit(self._run, job)
            return True

    def pick_up_queued(self) -> int:
        """Queue the store's ``queued`` jobs this process does not run yet (accepted by other
        processes of the same store) -> how many. Only the store's leader calls it."""
        count = 0
        for job in self.store.list_jobs(("queued",)):
            if self._queue(job):
                count += 1
        return count

    def resume_unfinished(self) -> None:
        """Resume (or end) the jobs this server may take over after a restart, then fail the
        maps left ``ingesting`` without a job. A store shared by several replicas hands out
        only jobs no live replica holds (``claim_unfinished``)."""
        claim = getattr(self.store, "claim_unfinished", None)
        jobs = claim() if claim is not None else self.store.list_jobs(("queued", "running"))
        for job in jobs:
            try:
                if self._settled_by_map(job):
                    continue
                if job.kind == "ingest" and job.source and Path(job.source).is_file():
                    logger.info("resuming ingest job %s for map %s", job.job_id, job.map_id)
                    self.store.update_job(job.job_id, state="queued", progress=0.0,
                                          message="queued again after a restart")
                    self._queue(job)
                else:
                    self._fail(job, "the server stopped during the job and its upload is "
                                    "gone; upload the map again")
            except StoreError as exc:  # e.g. another replica holds its lease now
                logger.info("not resuming job %s: %s", job.job_id, exc)
        try:
            for map_id in self.store.fail_orphan_maps(
                    "the server stopped during ingest; upload the map again"):
                logger.warning("map %s was left ingesting without a job: marked failed", map_id)
        except StoreError as exc:
            logger.warning("could not fail maps left ingesting: %s", exc)

    def _settled_by_map(self, job: JobRecord) -> bool:
        """End a job whose map already ended -> True (False: the job must run).

        A map ``ready`` means the job was killed after ``publish_map``: the job succeeded
        (then its upload is removed, in that order). A map ``failed`` or ``unhealthy`` is
        never published by a job: the job fails with the map's reason."""
        try:
            record = self.store.get_map(job.map_id)
        except MapNotFound:
            return False  # deleted: the run finds out and ends the job
        if record.state == "ingesting":
            return False
        if record.state == "ready":
            self.store.update_job(job.job_id, state="succeeded", progress=1.0, message="ready")
            self._count("succeeded")
            logger.info("job %s: map %s was already published; job marked succeeded",
                        job.job_id, job.map_id)
        else:
            self._fail(job, record.message or f"the map is {record.state}")
        if job.source:
            Path(job.source).unlink(missing_ok=True)
        return True

    def wait(self, job_id: str, timeout: float | None = None) -> None:
        """Block until the job ends (tests, CLI)."""
        with self._lock:
            future = self._futures.get(job_id)
        if future is not None:
            future.result(timeout=timeout)

    def shutdown(self, wait: bool = True) -> None:
        self._pool.shutdown(wait=wait, cancel_futures=True)  # queued jobs resume at start

    # ---------------------------------------------------------------- the job
    def _run(self, job: JobRecord) -> None:
        staging = None
        try:
            if self._settled_by_map(job):
                return
            self.store.update_job(job.job_id, state="running", progress=0.0, message="unpacking")
            self.store.clear_staging(job.map_id)  # what a killed run of this job left
            staging = self.store.new_staging_dir(job.map_id)
            summary = self._build(job, Path(job.source), staging)
            self.store.publish_map(job.map_id, staging, summary)
            staging = None
            # the job's end first, then its upload: a kill in between leaves a stray upload
            # (store check removes it), never a ready map whose job must be re-run
            self.store.update_job(job.job_id, state="succeeded", progress=1.0, message="ready")
            Path(job.source).unlink(missing_ok=True)
            self._count("succeeded")
            logger.info("map %s ready (%d points, %d images)", job.map_id,
                        summary.num_points, summary.num_images)
        except Exception as exc:  # noqa: BLE001 - every failure must end the job
            from cloudvision_vps.mapstore.format import MapFormatError

            if isinstance(exc, MapFormatError):
                reason = f"invalid map: {exc}"
            elif isinstance(exc, MapNotFound):
                reason = "the map was deleted during ingest"
            else:
                logger.exception("ingest job %s failed", job.job_id)
                reason = f"ingest failed: {type(exc).__name__}: {exc}"
            names = {job.source: "upload"} if job.source else {}
            if staging is not None:
                names.update({staging / MAP_SUBDIR: MAP_SUBDIR,
                              staging / PREPARED_SUBDIR: PREPARED_SUBDIR, staging: "staging"})
            reason = public_reason(reason, names)
            # clean up first: once the job reads 'failed', nothing of it is left on disk
            if staging is not None:
                shutil.rmtree(staging, ignore_errors=True)
            Path(job.source).unlink(missing_ok=True)
            self._fail(job, reason)
        finally:
            with self._lock:
                self._futures.pop(job.job_id, None)

    def _build(self, job: JobRecord, archive: Path, staging: Path) -> MapSummary:
        from cloudvision_vps.mapstore.format import read_map, unpack_map

        map_dir = staging / MAP_SUBDIR
        unpack_map(archive, map_dir, max_total_bytes=self.max_unpacked_bytes)
        self._progress(job, 0.1, "reading map", force=True)
        map_data = read_map(map_dir, verify=False)  # unpack_map verified the checksums
        self._progress(job, 0.2, "preparing map", force=True)

        def progress(done, total=None, *args, **kwargs):  # (done, total) or (fraction,)
            try:
                f = float(done) / float(total) if total else float(done)
                f = min(max(f, 0.0), 1.0)
            except (TypeError, ValueError, ZeroDivisionError):
                return
            self._progress(job, 0.2 + 0.7 * f, "preparing map")

        prepared = self.engine.prepare_map(map_data, progress=progress)
        self._progress(job, 0.9, "saving prepared map", force=True)
        target = staging / PREPARED_SUBDIR
        try:
            prepared.save(target)  # PreparedMap.save creates the folder (atomically)
        except FileNotFoundError:
            if target.exists():
                raise
            target.mkdir()  # an engine whose save() writes into an existing folder
            prepared.save(target)
        write_prepared_checksums(staging)  # checked whenever the map is loaded
        points = np.asarray(map_data.points)
        has_points = points.ndim == 2 and len(points) > 0
        return MapSummary(
            num_points=int(len(points)), num_images=len(map_data.images),
            bounds_min=points.min(0).astype(float).tolist() if has_points else None,
            bounds_max=points.max(0).astype(float).tolist() if has_points else None,
            metadata=dict(map_data.metadata or {}),
        )

    def _progress(self, job: JobRecord, fraction: float, message: str, force: bool = False):
        now = time.monotonic()
        last = getattr(job, "_last_write", 0.0)
        if force or now - last >= _PROGRESS_WRITE_INTERVAL_S:
            object.__setattr__(job, "_last_write", now)
            self.store.update_job(job.job_id, progress=round(fraction, 4), message=message)

    def _fail(self, job: JobRecord, reason: str) -> None:
        """The job and its map (unless no longer ingesting) failed, in one transaction."""
        logger.warning("ingest job %s for map %s failed: %s", job.job_id, job.map_id, reason)
        try:
            self.store.fail_job_and_map(job.job_id, job.map_id, reason)
        except (MapNotFound, JobNotFound):
            pass
        except StoreError as exc:  # another replica holds the job's lease
            logger.info("could not mark job %s failed: %s", job.job_id, exc)
        self._count("failed")

    def _count(self, state: str) -> None:
        if self.metrics is not None:
            self.metrics.jobs_total.labels(state=state).inc()
