"""The embedded map store: a local folder plus one SQLite database.

Layout of the store folder::

    cloudvision.sqlite          maps and jobs tables (WAL: several processes may share it)
    leader.lock                 flock'ed by the one process that runs jobs (serve --workers)
    maps/<map_id>/              published maps: map/ (format v1) and prepared/ (engine)
    staging/<map_id>.<token>/   maps being assembled by an ingest job
    uploads/<token>.part        uploaded archives waiting for (or used by) their job
    trash/<map_id>.<token>/     folders of deleted maps being removed

All moves are ``os.replace`` within the same file system, so a folder appears under ``maps/``
whole or not at all, and the ``ready`` state is written only after it is there.
"""
from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import sqlite3
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

from cloudvision_vps.mapstore.format.atomic import fsync_dir

from .base import (
    ACTIVE_JOB_STATES,
    JOB_STATES,
    MAP_STATES,
    CheckFinding,
    JobNotFound,
    JobRecord,
    MapConflict,
    MapNotFound,
    MapRecord,
    MapStore,
    MapSummary,
    StoreError,
    is_valid_id,
)
from .check import check_local_store
from .scratch import LocalScratch
from .scratch import check_id as _check_id

logger = logging.getLogger(__name__)

DB_NAME = "cloudvision.sqlite"
LEADER_LOCK_NAME = "leader.lock"  # flock'ed by the process that runs the jobs
SCHEMA_VERSION = 1
_SCHEMA = """
CREATE TABLE IF NOT EXISTS maps (
    map_id TEXT PRIMARY KEY, name TEXT NOT NULL, state TEXT NOT NULL,
    created_at REAL NOT NULL, updated_at REAL NOT NULL,
    num_points INTEGER NOT NULL DEFAULT 0, num_images INTEGER NOT NULL DEFAULT 0,
    bounds TEXT, metadata TEXT NOT NULL DEFAULT '{}', message TEXT NOT NULL DEFAULT '',
    size_bytes INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS jobs (
    job_id TEXT PRIMARY KEY, kind TEXT NOT NULL, map_id TEXT NOT NULL, state TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0, message TEXT NOT NULL DEFAULT '',
    created_at REAL NOT NULL, updated_at REAL NOT NULL, source TEXT NOT NULL DEFAULT ''
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state);
"""


def folder_size(path: Path) -> int:
    """Total size in bytes of the regular files below ``path``."""
    total = 0
    for root, _, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


class LocalMapStore(LocalScratch, MapStore):
    """``MapStore`` in a local folder (created if missing) with SQLite metadata."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root).expanduser().resolve()
        self.maps_dir = self.root / "maps"
        self.staging_dir = self.root / "staging"
        self.uploads_dir = self.root / "uploads"
        self.trash_dir = self.root / "trash"
        for d in (self.maps_dir, self.staging_dir, self.uploads_dir, self.trash_dir):
            d.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(
            self.root / DB_NAME, check_same_thread=False, isolation_level=None, timeout=30
        )
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        if version == 0:
            self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        elif version != SCHEMA_VERSION:
            raise StoreError(f"{self.root / DB_NAME}: schema version {version}, "
                             f"this build reads {SCHEMA_VERSION}")

    def __repr__(self) -> str:
        return f"LocalMapStore({str(self.root)!r})"

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def _query(self, sql: str, args: tuple = ()) -> list[sqlite3.Row]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def leader_lock_path(self) -> Path:
        return self.root / LEADER_LOCK_NAME

    # ---------------------------------------------------------------- scratch space
    def _trash_path(self, name: str) -> Path:
        return self.trash_dir / f"{name}.{secrets.token_hex(6)}"

    # ---------------------------------------------------------------- maps
    def create_map(self, map_id: str, name: str, job: JobRecord) -> MapRecord:
        _check_id(map_id)
        _check_id(job.job_id)
        now = time.time()
        with self._tx() as db:
            if db.execute("SELECT 1 FROM maps WHERE map_id=?", (map_id,)).fetchone():
                raise MapConflict(f"map {map_id!r} already exists")
            db.execute(
                "INSERT INTO maps (map_id, name, state, created_at, updated_at) "
                "VALUES (?, ?, 'ingesting', ?, ?)", (map_id, name, now, now),
            )
            db.execute(
                "INSERT INTO jobs (job_id, kind, map_id, state, progress, message, created_at,"
                " updated_at, source) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (job.job_id, job.kind, map_id, job.state, job.progress, job.message,
                 job.created_at, job.updated_at, job.source),
            )
        return self.get_map(map_id)

    def get_map(self, map_id: str) -> MapRecord:
        if not is_valid_id(map_id):
            raise MapNotFound(map_id)
        rows = self._query("SELECT * FROM maps WHERE map_id=?", (map_id,))
        if not rows:
            raise MapNotFound(map_id)
        return _map_from_row(rows[0])

    def list_maps(self) -> list[MapRecord]:
        return [_map_from_row(r) for r in self._query("SELECT * FROM maps ORDER BY created_at")]

    def publish_map(self, map_id: str, staging: Path, summary: MapSummary) -> MapRecord:
        staging = Path(staging)
        for sub in ("map", "prepared"):
            if not (staging / sub).is_dir():
                raise StoreError(f"{staging}: staging folder lacks {sub}/")
        record = self.get_map(map_id)
        if record.state != "ingesting":
            raise MapConflict(f"map {map_id!r} is {record.state}, not ingesting")
        target = self.maps_dir / map_id
        if target.exists():  # leftover of an earlier, interrupted attempt: never ready
            self._remove_folder(target, map_id)
        size = folder_size(staging)
        os.replace(staging, target)
        fsync_dir(self.maps_dir)
        bounds = None
        if summary.bounds_min is not None and summary.bounds_max is not None:
            bounds = json.dumps({"min": list(summary.bounds_min), "max": list(summary.bounds_max)})
        with self._tx() as db:
            cur = db.execute(
                "UPDATE maps SET state='ready', updated_at=?, num_points=?, num_images=?, "
                "bounds=?, metadata=?, message='', size_bytes=? WHERE map_id=? AND state='ingesting'",
                (time.time(), int(summary.num_points), int(summary.num_images), bounds,
                 json.dumps(summary.metadata, default=str), size, map_id),
            )
            published = cur.rowcount == 1
        if not published:  # deleted while we moved the files: take them back out
            self._remove_folder(target, map_id)
            raise MapNotFound(map_id)
        return self.get_map(map_id)

    def set_map_state(self, map_id: str, state: str, message: str = "") -> MapRecord:
        if state not in MAP_STATES:
            raise ValueError(f"unknown map state {state!r}; valid: {MAP_STATES}")
        with self._tx() as db:
            cur = db.execute("UPDATE maps SET state=?, message=?, updated_at=? WHERE map_id=?",
                             (state, message, time.time(), map_id))
            if cur.rowcount != 1:
                raise MapNotFound(map_id)
        return self.get_map(map_id)

    def delete_map(self, map_id: str) -> None:
        if not is_valid_id(map_id):
            raise MapNotFound(map_id)
        with self._tx() as db:
            row = db.execute("SELECT state FROM maps WHERE map_id=?", (map_id,)).fetchone()
            if row is None:
                raise MapNotFound(map_id)
            if row["state"] == "ingesting":
                raise MapConflict(f"map {map_id!r} is being ingested; delete it when the job ends")
            db.execute("DELETE FROM maps WHERE map_id=?", (map_id,))
        target = self.maps_dir / map_id
        if target.exists():
            self._remove_folder(target, map_id)

    def _remove_folder(self, folder: Path, map_id: str) -> None:
        """Move ``folder`` out of the way first (atomic), then delete it."""
        trash = self.trash_dir / f"{map_id}.{secrets.token_hex(6)}"
        os.replace(folder, trash)
        shutil.rmtree(trash, ignore_errors=True)

    def map_folder(self, map_id: str) -> Path:
        record = self.get_map(map_id)
        if record.state not in ("ready", "unhealthy"):
            raise MapConflict(f"map {map_id!r} is {record.state}")
        return self.maps_dir / map_id

    # ---------------------------------------------------------------- jobs
    def get_job(self, job_id: str) -> JobRecord:
        if not is_valid_id(job_id):
            raise JobNotFound(job_id)
        rows = self._query("SELECT * FROM jobs WHERE job_id=?", (job_id,))
        if not rows:
            raise JobNotFound(job_id)
        return JobRecord(**dict(rows[0]))

    def update_job(self, job_id, *, state=None, progress=None, message=None) -> JobRecord:
        if state is not None and state not in JOB_STATES:
            raise ValueError(f"unknown job state {state!r}; valid: {JOB_STATES}")
        sets, args = ["updated_at=?"], [time.time()]
        for col, val in (("state", state), ("progress", progress), ("message", message)):
            if val is not None:
                sets.append(f"{col}=?")
                args.append(val)
        with self._tx() as db:
            cur = db.execute(f"UPDATE jobs SET {', '.join(sets)} WHERE job_id=?", (*args, job_id))
            if cur.rowcount != 1:
                raise JobNotFound(job_id)
        return self.get_job(job_id)

    def fail_job_and_map(self, job_id: str, map_id: str, reason: str) -> None:
        now = time.time()
        with self._tx() as db:
            cur = db.execute("UPDATE jobs SET state='failed', message=?, updated_at=? "
                             "WHERE job_id=?", (reason, now, job_id))
            if cur.rowcount != 1:
                raise JobNotFound(job_id)
            db.execute("UPDATE maps SET state='failed', message=?, updated_at=? "
                       "WHERE map_id=? AND state='ingesting'", (reason, now, map_id))

    def fail_orphan_maps(self, reason: str) -> list[str]:
        marks = ",".join("?" * len(ACTIVE_JOB_STATES))
        with self._tx() as db:
            rows = db.execute(
                "SELECT map_id, (SELECT message FROM jobs WHERE jobs.map_id = maps.map_id AND "
                "jobs.state = 'failed' ORDER BY updated_at DESC LIMIT 1) AS last FROM maps "
                "WHERE state='ingesting' AND map_id NOT IN (SELECT map_id FROM jobs WHERE "
                f"state IN ({marks}))", ACTIVE_JOB_STATES).fetchall()
            now = time.time()
            for row in rows:
                db.execute("UPDATE maps SET state='failed', message=?, updated_at=? "
                           "WHERE map_id=?", (row["last"] or reason, now, row["map_id"]))
        return [row["map_id"] for row in rows]

    def list_jobs(self, states: Iterable[str] | None = None) -> list[JobRecord]:
        if states is None:
            rows = self._query("SELECT * FROM jobs ORDER BY created_at")
        else:
            states = tuple(states)
            marks = ",".join("?" * len(states))
            rows = self._query(
                f"SELECT * FROM jobs WHERE state IN ({marks}) ORDER BY created_at", states)
        return [JobRecord(**dict(r)) for r in rows]

    # ---------------------------------------------------------------- housekeeping
    def check(self, fix: bool = False) -> list[CheckFinding]:
        return check_local_store(self, fix=fix)


def _map_from_row(row: sqlite3.Row) -> MapRecord:
    bounds = json.loads(row["bounds"]) if row["bounds"] else None
    return MapRecord(
        map_id=row["map_id"], name=row["name"], state=row["state"],
        created_at=row["created_at"], updated_at=row["updated_at"],
        num_points=row["num_points"], num_images=row["num_images"],
        bounds_min=bounds["min"] if bounds else None, bounds_max=bounds["max"] if bounds else None,
        metadata=json.loads(row["metadata"] or "{}"), message=row["message"],
        size_bytes=row["size_bytes"],
    )


__all__ = ["LocalMapStore", "folder_size", "ACTIVE_JOB_STATES"]
