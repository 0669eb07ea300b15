"""The service objects of one app, built in its lifespan and kept on ``app.state.services``."""
from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from cloudvision_vps.mapstore.store import MapStore

from ..core.auth import KeyRing
from ..core.metrics import Metrics
from ..core.offenders import RepeatOffenders
from ..core.settings import Settings
from .engine import Engine, EngineFactory
from .ingest import IngestService
from .leader import JobCoordinator, LeaderLock
from .maps import MapCache

logger = logging.getLogger(__name__)


class InflightLimiter:
    """At most ``limit`` localize requests at once; the next is refused, never queued.
    Used from the event loop only, so a plain counter is enough."""

    def __init__(self, limit: int, metrics: Metrics | None = None):
        self.limit = limit
        self.current = 0
        self.metrics = metrics

    def try_acquire(self) -> bool:
        if self.current >= self.limit:
            return False
        self.current += 1
        if self.metrics:
            self.metrics.inflight.set(self.current)
        return True

    def release(self) -> None:
        self.current = max(0, self.current - 1)
        if self.metrics:
            self.metrics.inflight.set(self.current)


class DecodeBudget:
    """Bytes of query images being decoded at once, at most ``limit``; a request that would
    go over is refused (503), never queued. Used from the event loop only."""

    BYTES_PER_PIXEL = 14  # a 16-bit RGBA decode (8) + the BGR (3) and RGB (3) copies

    def __init__(self, limit: int):
        self.limit = int(limit)
        self.current = 0

    def cost(self, width: int, height: int) -> int:
        return self.BYTES_PER_PIXEL * int(width) * int(height)

    def try_acquire(self, nbytes: int) -> bool:
        if self.current + nbytes > self.limit and self.current > 0:
            return False  # one image alone may use the whole budget (its size was checked)
        self.current += nbytes
        return True

    def release(self, nbytes: int) -> None:
        self.current = max(0, self.current - nbytes)


@dataclass
class Services:
    settings: Settings
    keyring: KeyRing
    metrics: Metrics
    store: MapStore | None = None
    engine: Engine | None = None
    cache: MapCache | None = None
    ingest: IngestService | None = None
    limiter: InflightLimiter | None = None
    decode_budget: DecodeBudget | None = None
    localize_pool: ThreadPoolExecutor | None = None
    offenders: RepeatOffenders | None = None  # tarpit of repeated invalid localize requests
    coordinator: JobCoordinator | None = None  # embedded store: which process runs jobs
    ready: bool = False
    not_ready_reason: str = "starting"
    extra: dict = field(default_factory=dict)

    def start(self, engine_factory: EngineFactory) -> None:
        """Open the store, build the engine, resume jobs, preload maps (blocking)."""
        s = self.settings
        from cloudvision_vps.mapstore.store.factory import open_store

        self.store = open_store(s)  # local by default; CLOUDVISION_STORE_BACKEND=cloud
        self.not_ready_reason = "loading models"
        self.engine = engine_factory(s)
        self.cache = MapCache(self.store, self.engine, s.map_cache_bytes, self.metrics)
        lock_path = self.store.leader_lock_path()
        self.ingest = IngestService(
            self.store, self.engine, s.ingest_workers, max_unpacked_bytes=4 * s.max_upload_bytes,
            metrics=self.metrics, runs_jobs=None if lock_path is None else self.is_job_leader)
        self.limiter = InflightLimiter(s.max_inflight, self.metrics)
        self.decode_budget = DecodeBudget(s.decode_memory_bytes)
        self.offenders = RepeatOffenders(s.tarpit_after, s.tarpit_delay_s)
        self.localize_pool = ThreadPoolExecutor(max_workers=s.localize_workers,
                                                thread_name_prefix="localize")
        if lock_path is None:  # jobs coordinate by leases: every process runs its own
            self.ingest.resume_unfinished()
        else:  # one process of the store runs jobs and the recovery (services.leader)
            self.coordinator = JobCoordinator(LeaderLock(lock_path), self.ingest.resume_unfinished,
                                              self.ingest.pick_up_queued, s.job_poll_s)
            self.coordinator.start()
        self.sweep_orphan_uploads()
        self._stop_sweeps = threading.Event()
        self._sweeper = threading.Thread(target=self._sweep_loop, name="orphan-uploads",
                                         daemon=True)
        self._sweeper.start()
        if s.preload_maps:
            self.not_ready_reason = "loading maps"
            n = self.cache.preload()
            logger.info("preloaded %d map(s)", n)
        self.ready = True
        self.not_ready_reason = ""

    def sweep_orphan_uploads(self) -> int:
        """Remove upload files no queued or running job uses, once older than
        ``orphan_upload_age_s`` (killed or abandoned uploads) -> how many."""
        from cloudvision_vps.mapstore.store import ACTIVE_JOB_STATES

        remove = getattr(self.store, "remove_orphan_uploads", None)
        if remove is None:
            return 0
        try:
            in_use = [j.source for j in self.store.list_jobs(ACTIVE_JOB_STATES) if j.source]
            return remove(in_use, self.settings.orphan_upload_age_s)
        except Exception:  # noqa: BLE001 - a sweep must never stop the service
            logger.exception("sweeping orphan uploads failed")
            return 0

    def _sweep_loop(self) -> None:
        while not self._stop_sweeps.wait(self.settings.orphan_sweep_s):
            self.sweep_orphan_uploads()

    def is_job_leader(self) -> bool:
        return self.coordinator is not None and self.coordinator.is_leader

    @property
    def role(self) -> str:
        """``leader`` (runs the store's jobs), ``follower`` (records them for the leader) or
        ``replica`` (lease-coordinated store: runs the jobs it accepts)."""
        if self.coordinator is None:
            return "replica"
        return "leader" if self.coordinator.is_leader else "follower"

    def stop(self) -> None:
        self.ready = False
        self.not_ready_reason = "stopping"
        if getattr(self, "_stop_sweeps", None) is not None:
            self._stop_sweeps.set()
        if self.coordinator is not None:
            self.coordinator.stop()  # no new jobs; the lead is kept until the pool drained
        if self.ingest is not None:
            self.ingest.shutdown(wait=True)
        if self.coordinator is not None:
            self.coordinator.resign()
        if self.localize_pool is not None:
            self.localize_pool.shutdown(wait=True)
        if self.store is not None:
            self.store.close()
