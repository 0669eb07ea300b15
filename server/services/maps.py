"""Loaded maps: an LRU of prepared maps bounded by a memory budget."""
from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from typing import Any

from cloudvision.mapstore.store import PREPARED_SUBDIR, MapConflict, MapStore

from .engine import Engine

logger = logging.getLogger(__name__)


class MapCache:
    """Prepared maps by id, least recently used evicted first once the estimated memory
    exceeds ``budget_bytes`` (the map just loaded always stays, even if alone it is over)."""

    def __init__(self, store: MapStore, engine: Engine, budget_bytes: int, metrics=None):
        self.store = store
        self.engine = engine
        self.budget_bytes = int(budget_bytes)
        self.metrics = metrics
        self._entries: OrderedDict[str, tuple[Any, int]] = OrderedDict()
        self._lock = threading.Lock()
        self._loading: dict[str, threading.Lock] = {}

    @property
    def loaded_ids(self) -> list[str]:
        with self._lock:
            return list(self._entries)

    @property
    def loaded_bytes(self) -> int:
        with self._lock:
            return sum(n for _, n in self._entries.values())

    def get(self, map_id: str) -> Any:
        """The prepared map (loading it on a miss; blocking: call from a worker thread).
        Raises ``MapNotFound``, or ``MapConflict`` when the map is not ready."""
        with self._lock:
            hit = self._entries.get(map_id)
            if hit is not None:
                self._entries.move_to_end(map_id)
                return hit[0]
            load_lock = self._loading.setdefault(map_id, threading.Lock())
        with load_lock:  # one load per map at a time; others wait for it
            with self._lock:
                hit = self._entries.get(map_id)
                if hit is not None:
                    self._entries.move_to_end(map_id)
                    return hit[0]
            record = self.store.get_map(map_id)
            if record.state != "ready":
                raise MapConflict(f"map {map_id!r} is {record.state}, not ready")
            folder = self.store.map_folder(map_id) / PREPARED_SUBDIR
            prepared = self.engine.load_prepared(folder)
            nbytes = self.engine.prepared_nbytes(prepared, folder)
            with self._lock:
                self._entries[map_id] = (prepared, nbytes)
                self._evict_locked(keep=map_id)
                self._loading.pop(map_id, None)
            logger.info("loaded map %s (%.1f MB)", map_id, nbytes / 1e6)
            self._update_metrics()
            return prepared

    def fits(self, nbytes: int) -> bool:
        return self.loaded_bytes + nbytes <= self.budget_bytes

    def _evict_locked(self, keep: str) -> None:
        total = sum(n for _, n in self._entries.values())
        while total > self.budget_bytes and len(self._entries) > 1:
            oldest = next(iter(self._entries))
            if oldest == keep:
                self._entries.move_to_end(keep)
                continue
            _, n = self._entries.pop(oldest)
            total -= n
            logger.info("evicted map %s from memory (budget %d bytes)", oldest, self.budget_bytes)

    def evict(self, map_id: str) -> None:
        with self._lock:
            self._entries.pop(map_id, None)
        self._update_metrics()

    def preload(self) -> int:
        """Load ready maps, newest first, while they fit the budget. -> number loaded."""
        count = 0
        for record in sorted(self.store.list_maps(), key=lambda r: -r.created_at):
            if record.state != "ready":
                continue
            with self._lock:
                sizes = [n for _, n in self._entries.values()]
            estimate = max(record.size_bytes, sum(sizes) // len(sizes) if sizes else 0)
            if sizes and not self.fits(estimate):
                break
            try:
                self.get(record.map_id)
                count += 1
            except Exception:  # a broken map must not stop the service
                logger.exception("could not load map %s; marking it unhealthy", record.map_id)
                try:
                    self.store.set_map_state(record.map_id, "unhealthy", "prepared map failed "
                                             "to load; see the server log")
                except Exception:
                    logger.exception("could not mark map %s unhealthy", record.map_id)
        return count

    def _update_metrics(self) -> None:
        if self.metrics is not None:
            with self._lock:
                self.metrics.loaded_maps.set(len(self._entries))
                self.metrics.loaded_bytes.set(sum(n for _, n in self._entries.values()))
