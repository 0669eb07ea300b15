"""The service objects of one app, built in its lifespan and kept on ``app.state.services``."""
from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from cloudvision.mapstore.store import MapStore

from ..core.auth import KeyRing
from ..core.metrics import Metrics
from ..core.settings import Settings
from .engine import Engine, EngineFactory
from .ingest import IngestService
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
    localize_pool: ThreadPoolExecutor | None = None
    ready: bool = False
    not_ready_reason: str = "starting"
    extra: dict = field(default_factory=dict)

    def start(self, engine_factory: EngineFactory) -> None:
        """Open the store, build the engine, resume jobs, preload maps (blocking)."""
        s = self.settings
        from cloudvision.mapstore.store.factory import open_store

        self.store = open_store(s)  # local by default; CLOUDVISION_STORE_BACKEND=cloud
        self.not_ready_reason = "loading models"
        self.engine = engine_factory(s)
        self.cache = MapCache(self.store, self.engine, s.map_cache_bytes, self.metrics)
        self.ingest = IngestService(self.store, self.engine, s.ingest_workers,
                                    max_unpacked_bytes=4 * s.max_upload_bytes,
                                    metrics=self.metrics)
        self.limiter = InflightLimiter(s.max_inflight, self.metrics)
        self.localize_pool = ThreadPoolExecutor(max_workers=s.localize_workers,
                                                thread_name_prefix="localize")
        self.ingest.resume_unfinished()
        if s.preload_maps:
            self.not_ready_reason = "loading maps"
            n = self.cache.preload()
            logger.info("preloaded %d map(s)", n)
        self.ready = True
        self.not_ready_reason = ""

    def stop(self) -> None:
        self.ready = False
        self.not_ready_reason = "stopping"
        if self.ingest is not None:
            self.ingest.shutdown(wait=True)
        if self.localize_pool is not None:
            self.localize_pool.shutdown(wait=True)
        if self.store is not None:
            self.store.close()
