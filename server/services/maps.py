"""Loaded maps: an LRU of prepared maps bounded by a memory budget.

Loading a map checks its files first (``integrity.verify_published``: the map format's
checksums and the server's checksums of the prepared artefacts). A map whose files do not
verify, or whose prepared map does not load, is marked ``unhealthy`` with a reason naming the
file (never a server path) and answers ``MapUnhealthy``; the other maps keep serving.
"""
from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from typing import Any

from cloudvision_vps.mapstore.store import PREPARED_SUBDIR, MapConflict, MapNotFound, MapStore

from .engine import Engine
from .integrity import verify_published
from .redact import public_reason

logger = logging.getLogger(__name__)
_MAX_REASONS = 3
# a loaded map's store record is read again at most this often: a map deleted or marked
# unhealthy by another process of the store (serve --workers, replicas) stops serving here
REVALIDATE_S = 1.0


class MapUnhealthy(MapConflict):
    """The map's stored files are damaged (or its prepared map does not load); ``reason``
    names the file. The map is ``unhealthy`` in the store."""

    def __init__(self, map_id: str, reason: str):
        super().__init__(f"map {map_id} is unhealthy: {reason}")
        self.map_id = map_id
        self.reason = reason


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
        self._checked: dict[str, float] = {}  # map id -> monotonic time its record was read
        self._verified: set[tuple[str, float]] = set()  # (map id, updated_at) files verified

    @property
    def loaded_ids(self) -> list[str]:
        with self._lock:
            return list(self._entries)

    def is_loaded(self, map_id: str) -> bool:
        return map_id in self._entries  # a dict lookup: no lock needed for a hint

    @property
    def loaded_bytes(self) -> int:
        with self._lock:
            return sum(n for _, n in self._entries.values())

    def get(self, map_id: str) -> Any:
        """The prepared map (loading it on a miss; blocking: call from a worker thread).
        Raises ``MapNotFound``, ``MapUnhealthy`` when its files do not verify or load (the map
        is then marked unhealthy), or ``MapConflict`` when the map is not ready."""
        with self._lock:
            hit = self._entries.get(map_id)
            if hit is not None:
                self._entries.move_to_end(map_id)
                fresh = time.monotonic() - self._checked.get(map_id, 0.0) < REVALIDATE_S
            else:
                load_lock = self._loading.setdefault(map_id, threading.Lock())
        if hit is not None:
            if not fresh:
                self._revalidate(map_id)
            return hit[0]
        with load_lock:  # one load per map at a time; others wait for it
            with self._lock:
                hit = self._entries.get(map_id)
                if hit is not None:
                    self._entries.move_to_end(map_id)
                    return hit[0]
            try:
                record = self.store.get_map(map_id)
            except MapNotFound:
                self.evict(map_id)  # deleted (e.g. through another replica)
                raise
            if record.state == "unhealthy":
                raise MapUnhealthy(map_id, record.message or "see the server log")
            if record.state != "ready":
                raise MapConflict(f"map {map_id!r} is {record.state}, not ready")
            prepared, nbytes = self._load(map_id)
            with self._lock:
                self._entries[map_id] = (prepared, nbytes)
                self._checked[map_id] = time.monotonic()
                self._evict_locked(keep=map_id)
                self._loading.pop(map_id, None)
            logger.info("loaded map %s (%.1f MB)", map_id, nbytes / 1e6)
            self._update_metrics()
            return prepared

    def _revalidate(self, map_id: str) -> None:
        """Read a loaded map's record again; evict it and raise when it is gone or no longer
        ready (changed by another process of the store)."""
        try:
            record = self.store.get_map(map_id)
        except MapNotFound:
            self.evict(map_id)
            raise
        if record.state != "ready":
            self.evict(map_id)
            if record.state == "unhealthy":
                raise MapUnhealthy(map_id, record.message or "see the server log")
            raise MapConflict(f"map {map_id!r} is {record.state}, not ready")
        with self._lock:
            self._checked[map_id] = time.monotonic()

    def _verified_root(self, map_id: str):
        """Fetch (remote stores) and verify a map's files -> its folder; marks it unhealthy
        and raises ``MapUnhealthy`` when they are damaged."""
        from cloudvision_vps.mapstore.store.s3 import BlobIntegrityError

        try:
            root = self.store.map_folder(map_id)
        except BlobIntegrityError as exc:  # the remote copy does not match its manifest
            raise self._unhealthy(map_id, public_reason(str(exc))) from None
        problems = verify_published(root)
        if problems:
            more = f" (+{len(problems) - _MAX_REASONS} more)" if len(problems) > _MAX_REASONS \
                else ""
            raise self._unhealthy(map_id, "; ".join(problems[:_MAX_REASONS]) + more)
        return root

    def ensure_verified(self, map_id: str, updated_at: float) -> None:
        """For readers of a map's files other than localize (the viewer): raise
        ``MapUnhealthy`` unless its files verify. A loaded map was verified when it loaded;
        another is verified once per version of its record (blocking: a worker thread)."""
        if self.is_loaded(map_id) or (map_id, updated_at) in self._verified:
            return
        self._verified_root(map_id)
        with self._lock:
            self._verified.add((map_id, updated_at))

    def reverify(self, map_id: str):
        """Verify and load a ready or unhealthy map again (an operator repaired its files, or
        suspects them) -> its record after: ``ready`` when everything verifies and loads
        (an unhealthy map becomes ready again), else ``unhealthy`` with the new reason."""
        record = self.store.get_map(map_id)
        if record.state not in ("ready", "unhealthy"):
            raise MapConflict(f"map {map_id!r} is {record.state}: only ready or unhealthy maps "
                              "are verified")
        self.evict(map_id)
        with self._lock:
            load_lock = self._loading.setdefault(map_id, threading.Lock())
        with load_lock:
            try:
                prepared, nbytes = self._load(map_id)
            except MapUnhealthy:
                return self.store.get_map(map_id)
            if record.state == "unhealthy":
                record = self.store.set_map_state(map_id, "ready", "")
                logger.warning("map %s verifies again: ready", map_id)
            with self._lock:
                self._entries[map_id] = (prepared, nbytes)
                self._checked[map_id] = time.monotonic()
                self._evict_locked(keep=map_id)
                self._loading.pop(map_id, None)
        self._update_metrics()
        return record

    def _load(self, map_id: str) -> tuple[Any, int]:
        """Fetch (remote stores), verify and load one ready map -> (prepared, nbytes); marks it
        unhealthy and raises ``MapUnhealthy`` when its files are damaged."""
        root = self._verified_root(map_id)
        folder = root / PREPARED_SUBDIR
        try:
            prepared = self.engine.load_prepared(folder)
        except Exception as exc:  # noqa: BLE001 - any load failure makes the map unhealthy
            logger.exception("prepared map of %s failed to load", map_id)
            text = public_reason(f"{type(exc).__name__}: {exc}", {folder: PREPARED_SUBDIR})
            raise self._unhealthy(map_id, f"prepared map failed to load: {text[:300]}") \
                from None
        return prepared, self.engine.prepared_nbytes(prepared, folder)

    def _unhealthy(self, map_id: str, reason: str) -> MapUnhealthy:
        logger.error("map %s is unhealthy: %s", map_id, reason)
        try:
            self.store.set_map_state(map_id, "unhealthy", reason)
        except MapNotFound:
            pass
        except Exception:  # noqa: BLE001 - the answer stays MapUnhealthy
            logger.exception("could not mark map %s unhealthy", map_id)
        self.evict(map_id)
        return MapUnhealthy(map_id, reason)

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
            self._checked.pop(map_id, None)
        self._update_metrics()

    def preload(self) -> int:
        """Load ready maps, newest first, while they fit the budget, and verify unhealthy ones
        again (files repaired since: ready again). -> number loaded."""
        count = 0
        for record in sorted(self.store.list_maps(), key=lambda r: -r.created_at):
            if record.state == "unhealthy":
                try:
                    if self.reverify(record.map_id).state == "ready":
                        count += 1
                except (MapConflict, MapNotFound) as exc:
                    logger.warning("not verifying map %s again: %s", record.map_id, exc)
                except Exception:  # a broken store must not stop the service
                    logger.exception("could not verify map %s", record.map_id)
                continue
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
            except (MapConflict, MapNotFound) as exc:  # unhealthy (marked), or changed meanwhile
                logger.warning("not preloading map %s: %s", record.map_id, exc)
            except Exception:  # a broken store must not stop the service
                logger.exception("could not load map %s", record.map_id)
        return count

    def _update_metrics(self) -> None:
        if self.metrics is not None:
            with self._lock:
                self.metrics.loaded_maps.set(len(self._entries))
                self.metrics.loaded_bytes.set(sum(n for _, n in self._entries.values()))
