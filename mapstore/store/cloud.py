"""The scale-out map store: map files in S3-compatible object storage, map and job metadata
in PostgreSQL, shared by any number of server replicas.

- **Publish**: upload every file of the staging folder under a fresh prefix
  ``<map_id>/<generation>/``, then one metadata transaction flips the map from ``ingesting`` to
  ``ready`` and records the prefix and a manifest (size + SHA-256 of every file). A reader
  never sees a generation before it is complete; a failed or lost publish leaves objects no
  record points at (removed by ``check(fix=True)``).
- **Delete**: the metadata row first (readers get 404 at once), then the objects.
- **map_folder**: a local cache folder per generation, downloaded on first use into a temp
  folder, every file checked against the manifest and the map format's own checksums, then
  renamed into place.
- **Jobs** carry an ``owner`` and a ``lease_until`` (database clock). The replica that accepts
  an upload owns its job and renews the lease from a heartbeat thread; a job held by a live
  lease of another replica cannot be changed (``JobLeased``), so two replicas never run the
  same job. The heartbeat also *reaps*: an active job whose lease ran out (its replica died,
  e.g. SIGKILL mid-ingest) is marked failed, its map failed and its partial objects removed.
  ``claim_unfinished`` hands a starting replica the jobs it may take over
  (``SELECT ... FOR UPDATE SKIP LOCKED``).
"""
from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from .base import (
    ACTIVE_JOB_STATES,
    JOB_STATES,
    MAP_STATES,
    MAP_SUBDIR,
    PREPARED_SUBDIR,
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
from .cloud_check import Publication, check_cloud_store
from .pg import NOW, Database
from .scratch import LocalScratch
from .scratch import check_id as _check_id
from .s3 import BlobIntegrityError, BlobStore, folder_manifest

logger = logging.getLogger(__name__)
_ACTIVE = "('queued', 'running')"
_JOB_COLS = "job_id, kind, map_id, state, progress, message, created_at, updated_at, source"


class JobLeased(StoreError):
    """The job is being run by another live replica; it cannot be changed from here."""


@dataclass
class CloudStoreConfig:
    database_url: str
    s3_bucket: str
    cache_dir: Path
    s3_endpoint_url: str | None = None
    s3_region: str | None = None
    s3_key_prefix: str = ""
    s3_create_bucket: bool = True
    job_lease_s: float = 30.0
    db_pool_size: int = 4  # PostgreSQL connections per replica (all threads share them)

    def __post_init__(self) -> None:
        self.cache_dir = Path(self.cache_dir).expanduser()
        if not self.job_lease_s > 0:
            raise ValueError(f"job_lease_s must be > 0, got {self.job_lease_s}")
        if isinstance(self.db_pool_size, bool) or int(self.db_pool_size) < 1:
            raise ValueError(f"db_pool_size must be an integer >= 1, got {self.db_pool_size}")
        self.db_pool_size = int(self.db_pool_size)


class CloudMapStore(LocalScratch, MapStore):
    """``MapStore`` over S3 + PostgreSQL with a local cache folder (see the module docstring).

    Local cache layout (``config.cache_dir``)::

        maps/<map_id>/<generation>/   downloaded (or just published) maps: map/ + prepared/
        staging/<map_id>.<token>/     maps being assembled by an ingest job of this replica
        uploads/<token>.part          uploaded archives of this replica's jobs
        tmp/<token>/                  downloads in progress
    """

    def __init__(self, config: CloudStoreConfig, *, start_heartbeat: bool = True):
        self.config = config
        self.cache_dir = config.cache_dir.resolve()
        self.maps_dir = self.cache_dir / "maps"
        self.staging_dir = self.cache_dir / "staging"
        self.uploads_dir = self.cache_dir / "uploads"
        self.tmp_dir = self.cache_dir / "tmp"
        for d in (self.maps_dir, self.staging_dir, self.uploads_dir, self.tmp_dir):
            d.mkdir(parents=True, exist_ok=True)
        for leftover in self.tmp_dir.iterdir():  # downloads of processes that are gone
            if not _pid_alive(_tmp_owner(leftover.name)):  # (serve --workers share the cache)
                shutil.rmtree(leftover, ignore_errors=True)
        self.owner = f"{socket.gethostname()}/{os.getpid()}/{secrets.token_hex(4)}"
        self.lease_s = float(config.job_lease_s)
        self.db = Database(config.database_url, pool_size=config.db_pool_size)
        try:
            self.blobs = BlobStore(config.s3_bucket, endpoint_url=config.s3_endpoint_url,
                                   region=config.s3_region, key_prefix=config.s3_key_prefix,
                                   create_bucket=config.s3_create_bucket)
        except BaseException:
            self.db.close()
            raise
        self._owned: set[str] = set()
        self._owned_lock = threading.Lock()
        self._map_locks: dict[str, threading.Lock] = {}
        self._map_locks_lock = threading.Lock()
        self._stop = threading.Event()
        self._heartbeat: threading.Thread | None = None
        if start_heartbeat:
            self._heartbeat = threading.Thread(target=self._heartbeat_loop, daemon=True,
                                               name="store-heartbeat")
            self._heartbeat.start()

    def __repr__(self) -> str:
        return f"CloudMapStore({self.db!r}, {self.blobs!r}, cache={str(self.cache_dir)!r})"

    def close(self) -> None:
        self._stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join(timeout=5)
        self.db.close()

    # ---------------------------------------------------------------- scratch space
    def _trash_path(self, name: str) -> Path:
        # the pid lets a starting process remove only the leftovers of processes that are gone
        return self.tmp_dir / f"staging-{secrets.token_hex(6)}.{os.getpid()}"

    # ---------------------------------------------------------------- maps
    def create_map(self, map_id: str, name: str, job: JobRecord) -> MapRecord:
        _check_id(map_id)
        _check_id(job.job_id)
        now = time.time()
        with self.db.tx() as cur:
            cur.execute("INSERT INTO cloudvision_maps (map_id, name, state, created_at, updated_at)"
                        " VALUES (%s, %s, 'ingesting', %s, %s) ON CONFLICT DO NOTHING",
                        (map_id, name, now, now))
            if cur.rowcount != 1:
                raise MapConflict(f"map {map_id!r} already exists")
            cur.execute(
                f"INSERT INTO cloudvision_jobs ({_JOB_COLS}, owner, lease_until) VALUES "
                f"(%s, %s, %s, %s, %s, %s, %s, %s, %s, %s, {NOW} + %s)",
                (job.job_id, job.kind, map_id, job.state, job.progress, job.message,
                 job.created_at, job.updated_at, job.source, self.owner, self.lease_s))
        if job.state in ACTIVE_JOB_STATES:
            with self._owned_lock:
                self._owned.add(job.job_id)
        return self.get_map(map_id)

    def get_map(self, map_id: str) -> MapRecord:
        return _map_from_row(self._map_row(map_id))

    def _map_row(self, map_id: str) -> dict:
        if not is_valid_id(map_id):
            raise MapNotFound(map_id)
        with self.db.tx() as cur:
            cur.execute("SELECT * FROM cloudvision_maps WHERE map_id=%s", (map_id,))
            row = cur.fetchone()
        if row is None:
            raise MapNotFound(map_id)
        return row

    def list_maps(self) -> list[MapRecord]:
        with self.db.tx() as cur:
            cur.execute("SELECT * FROM cloudvision_maps ORDER BY created_at, map_id")
            return [_map_from_row(r) for r in cur.fetchall()]

    def publish_map(self, map_id: str, staging: Path, summary: MapSummary) -> MapRecord:
        staging = Path(staging)
        for sub in (MAP_SUBDIR, PREPARED_SUBDIR):
            if not (staging / sub).is_dir():
                raise StoreError(f"{staging}: staging folder lacks {sub}/")
        record = self.get_map(map_id)
        if record.state != "ingesting":
            raise MapConflict(f"map {map_id!r} is {record.state}, not ingesting")
        manifest = folder_manifest(staging)
        size = sum(e["size"] for e in manifest.values())
        prefix = self.blobs.new_generation_prefix(map_id)
        try:
            self.blobs.upload_folder(staging, prefix, manifest)
        except BaseException:
            self._delete_objects(prefix)
            raise
        bounds = None
        if summary.bounds_min is not None and summary.bounds_max is not None:
            bounds = json.dumps({"min": list(summary.bounds_min), "max": list(summary.bounds_max)})
        with self.db.tx() as cur:  # the one step that makes the map visible
            cur.execute(
                "UPDATE cloudvision_maps SET state='ready', updated_at=%s, num_points=%s, "
                "num_images=%s, bounds=%s, metadata=%s, message='', size_bytes=%s, prefix=%s, "
                "manifest=%s WHERE map_id=%s AND state='ingesting'",
                (time.time(), int(summary.num_points), int(summary.num_images), bounds,
                 json.dumps(summary.metadata, default=str), size, prefix, json.dumps(manifest),
                 map_id))
            published = cur.rowcount == 1
        if not published:  # deleted or failed (e.g. reaped) while we uploaded
            self._delete_objects(prefix)
            self.get_map(map_id)  # raises MapNotFound when it is gone
            raise MapConflict(f"map {map_id!r} stopped ingesting during the upload")
        local = self.maps_dir / map_id / _generation(prefix)
        try:  # the staging folder already is this generation: no download on this replica
            local.parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging, local)
        except OSError as exc:
            logger.warning("could not keep %s as the cache of map %s: %s", staging, map_id, exc)
            shutil.rmtree(staging, ignore_errors=True)
        logger.info("published map %s under s3://%s/%s (%d files, %d bytes)", map_id,
                    self.blobs.bucket, prefix, len(manifest), size)
        return self.get_map(map_id)

    def set_map_state(self, map_id: str, state: str, message: str = "") -> MapRecord:
        if state not in MAP_STATES:
            raise ValueError(f"unknown map state {state!r}; valid: {MAP_STATES}")
        with self.db.tx() as cur:
            cur.execute("UPDATE cloudvision_maps SET state=%s, message=%s, updated_at=%s "
                        "WHERE map_id=%s", (state, message, time.time(), map_id))
            if cur.rowcount != 1:
                raise MapNotFound(map_id)
        return self.get_map(map_id)

    def delete_map(self, map_id: str) -> None:
        if not is_valid_id(map_id):
            raise MapNotFound(map_id)
        with self.db.tx() as cur:
            cur.execute("SELECT state FROM cloudvision_maps WHERE map_id=%s FOR UPDATE",
                        (map_id,))
            row = cur.fetchone()
            if row is None:
                raise MapNotFound(map_id)
            if row["state"] == "ingesting":
                raise MapConflict(f"map {map_id!r} is being ingested; delete it when the job ends")
            cur.execute("DELETE FROM cloudvision_maps WHERE map_id=%s", (map_id,))
        self._delete_objects(self.blobs.map_prefix(map_id))
        self._drop_cache(map_id)

    def _delete_objects(self, prefix: str) -> None:
        """Best effort: a failure leaves objects that ``check(fix=True)`` removes later."""
        try:
            self.blobs.delete_prefix(prefix)
        except Exception as exc:  # noqa: BLE001
            logger.warning("could not delete s3://%s/%s (check --fix removes it later): %s",
                           self.blobs.bucket, prefix, exc)

    def _drop_cache(self, map_id: str, keep: str | None = None) -> None:
        folder = self.maps_dir / map_id
        if not folder.is_dir():
            return
        for gen in folder.iterdir():
            if gen.name != keep:
                trash = self.tmp_dir / f"drop-{secrets.token_hex(6)}.{os.getpid()}"
                try:
                    os.replace(gen, trash)
                except OSError:
                    continue
                shutil.rmtree(trash, ignore_errors=True)
        if keep is None:
            try:
                folder.rmdir()
            except OSError:
                pass

    def map_folder(self, map_id: str) -> Path:
        row = self._map_row(map_id)
        if row["state"] not in ("ready", "unhealthy") or not row["prefix"]:
            raise MapConflict(f"map {map_id!r} is {row['state']}")
        gen = _generation(row["prefix"])
        local = self.maps_dir / map_id / gen
        if local.is_dir():
            return local
        with self._map_lock(map_id):
            if not local.is_dir():
                self._download(map_id, row["prefix"], row["manifest"] or {}, local)
        return local

    def _map_lock(self, map_id: str) -> threading.Lock:
        with self._map_locks_lock:
            return self._map_locks.setdefault(map_id, threading.Lock())

    def _download(self, map_id: str, prefix: str, manifest: dict, local: Path) -> None:
        from cloudvision_vps.mapstore.format import MapFormatError, read_map_metadata

        t0 = time.monotonic()
        tmp = self.tmp_dir / f"{map_id}.{secrets.token_hex(6)}.{os.getpid()}"
        try:
            self.blobs.download_folder(prefix, manifest, tmp)
            try:  # the map format's own checksums must agree with what was published
                info = read_map_metadata(tmp / MAP_SUBDIR)
            except MapFormatError as exc:
                raise BlobIntegrityError(f"map {map_id}: downloaded map is invalid: {exc}") \
                    from None
            for rel, entry in info.files.items():
                got = manifest.get(f"{MAP_SUBDIR}/{rel}")
                if got is None or got["sha256"] != entry["sha256"]:
                    raise BlobIntegrityError(
                        f"map {map_id}: {MAP_SUBDIR}/{rel} does not match the map's "
                        "manifest.json checksum")
            local.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.replace(tmp, local)
            except OSError:
                if not local.is_dir():
                    raise
                # another process of this cache (serve --workers) placed the same generation
                logger.info("map %s: generation %s already downloaded by another process",
                            map_id, local.name)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        self._drop_cache(map_id, keep=local.name)
        logger.info("downloaded map %s (%d files) in %.2f s", map_id, len(manifest),
                    time.monotonic() - t0)

    # ---------------------------------------------------------------- jobs
    def get_job(self, job_id: str) -> JobRecord:
        if not is_valid_id(job_id):
            raise JobNotFound(job_id)
        with self.db.tx() as cur:
            cur.execute(f"SELECT {_JOB_COLS} FROM cloudvision_jobs WHERE job_id=%s", (job_id,))
            row = cur.fetchone()
        if row is None:
            raise JobNotFound(job_id)
        return JobRecord(**row)

    def update_job(self, job_id, *, state=None, progress=None, message=None) -> JobRecord:
        """Update a job; this replica becomes its owner. Raises ``JobLeased`` while another
        live replica holds the job's lease, ``JobNotFound`` when there is no such job."""
        if state is not None and state not in JOB_STATES:
            raise ValueError(f"unknown job state {state!r}; valid: {JOB_STATES}")
        if not is_valid_id(job_id):
            raise JobNotFound(job_id)
        sets, args = ["updated_at=%s", "owner=%s"], [time.time(), self.owner]
        for col, val in (("state", state), ("progress", progress), ("message", message)):
            if val is not None:
                sets.append(f"{col}=%s")
                args.append(val)
        sets.append(f"lease_until = CASE WHEN COALESCE(%s, state) IN {_ACTIVE} "
                    f"THEN {NOW} + %s ELSE NULL END")
        args += [state, self.lease_s]
        with self.db.tx() as cur:
            cur.execute(
                f"UPDATE cloudvision_jobs SET {', '.join(sets)} WHERE job_id=%s AND ("
                f"state NOT IN {_ACTIVE} OR owner IS NULL OR owner=%s OR lease_until IS NULL "
                f"OR lease_until < {NOW}) RETURNING {_JOB_COLS}",
                (*args, job_id, self.owner))
            row = cur.fetchone()
            if row is None:
                cur.execute("SELECT owner, lease_until - " + NOW + " AS left_s FROM "
                            "cloudvision_jobs WHERE job_id=%s", (job_id,))
                held = cur.fetchone()
        if row is None:
            if held is None:
                raise JobNotFound(job_id)
            raise JobLeased(f"job {job_id!r} is being run by replica {held['owner']} (lease "
                            f"runs out in {max(held['left_s'] or 0.0, 0.0):.1f} s)")
        with self._owned_lock:
            if row["state"] in ACTIVE_JOB_STATES:
                self._owned.add(job_id)
            else:
                self._owned.discard(job_id)
        return JobRecord(**row)

    def fail_job_and_map(self, job_id: str, map_id: str, reason: str) -> None:
        """See ``MapStore``; raises ``JobLeased`` while another live replica holds the job."""
        if not is_valid_id(job_id):
            raise JobNotFound(job_id)
        now = time.time()
        with self.db.tx() as cur:
            cur.execute(
                "UPDATE cloudvision_jobs SET state='failed', message=%s, updated_at=%s, "
                f"owner=%s, lease_until=NULL WHERE job_id=%s AND (state NOT IN {_ACTIVE} OR "
                f"owner IS NULL OR owner=%s OR lease_until IS NULL OR lease_until < {NOW}) "
                "RETURNING job_id", (reason, now, self.owner, job_id, self.owner))
            if cur.fetchone() is None:
                cur.execute("SELECT owner FROM cloudvision_jobs WHERE job_id=%s", (job_id,))
                held = cur.fetchone()
                if held is None:
                    raise JobNotFound(job_id)
                raise JobLeased(f"job {job_id!r} is being run by replica {held['owner']}")
            cur.execute("UPDATE cloudvision_maps SET state='failed', message=%s, updated_at=%s "
                        "WHERE map_id=%s AND state='ingesting'", (reason, now, map_id))
        with self._owned_lock:
            self._owned.discard(job_id)

    def fail_orphan_maps(self, reason: str) -> list[str]:
        with self.db.tx() as cur:
            cur.execute(
                "UPDATE cloudvision_maps AS m SET state='failed', updated_at=%s, message="
                "COALESCE((SELECT j.message FROM cloudvision_jobs AS j WHERE j.map_id = m.map_id"
                " AND j.state = 'failed' ORDER BY j.updated_at DESC LIMIT 1), %s) "
                "WHERE m.state='ingesting' AND NOT EXISTS (SELECT 1 FROM cloudvision_jobs AS a "
                f"WHERE a.map_id = m.map_id AND a.state IN {_ACTIVE}) RETURNING m.map_id",
                (time.time(), reason))
            return [r["map_id"] for r in cur.fetchall()]

    def list_jobs(self, states: Iterable[str] | None = None) -> list[JobRecord]:
        with self.db.tx() as cur:
            if states is None:
                cur.execute(f"SELECT {_JOB_COLS} FROM cloudvision_jobs ORDER BY created_at")
            else:
                cur.execute(f"SELECT {_JOB_COLS} FROM cloudvision_jobs WHERE state = ANY(%s) "
                            "ORDER BY created_at", (list(states),))
            return [JobRecord(**r) for r in cur.fetchall()]

    def claim_unfinished(self) -> list[JobRecord]:
        """Active jobs no live replica holds (no owner, this replica, or lease run out), now
        leased to this replica: what a starting replica should resume or fail. Jobs locked
        by a concurrent claim are skipped, so each job goes to exactly one replica."""
        with self.db.tx() as cur:
            cur.execute(
                f"SELECT job_id FROM cloudvision_jobs WHERE state IN {_ACTIVE} AND (owner IS "
                f"NULL OR owner=%s OR lease_until IS NULL OR lease_until < {NOW}) "
                "ORDER BY created_at FOR UPDATE SKIP LOCKED", (self.owner,))
            ids = [r["job_id"] for r in cur.fetchall()]
            if not ids:
                return []
            cur.execute(f"UPDATE cloudvision_jobs SET owner=%s, lease_until={NOW} + %s "
                        f"WHERE job_id = ANY(%s) RETURNING {_JOB_COLS}",
                        (self.owner, self.lease_s, ids))
            jobs = sorted((JobRecord(**r) for r in cur.fetchall()), key=lambda j: j.created_at)
        with self._owned_lock:
            self._owned.update(j.job_id for j in jobs)
        return jobs

    def reap_expired_jobs(self) -> list[JobRecord]:
        """Fail the active jobs whose owner's lease ran out (the replica died), fail their
        maps (still ``ingesting``: their files were not published) and remove the objects
        they may have uploaded. A job whose map is already ``ready`` (the replica died after
        publishing) is marked succeeded instead. -> the jobs failed here."""
        reason = ("the replica running this job stopped (its lease ran out); "
                  "upload the map again")
        with self.db.tx() as cur:
            cur.execute(
                f"SELECT job_id FROM cloudvision_jobs WHERE state IN {_ACTIVE} AND "
                f"lease_until < {NOW} AND owner IS DISTINCT FROM %s FOR UPDATE SKIP LOCKED",
                (self.owner,))
            ids = [r["job_id"] for r in cur.fetchall()]
            if not ids:
                return []
            now = time.time()
            # the replica died after publishing: the map is whole, the job just succeeded
            cur.execute("UPDATE cloudvision_jobs AS j SET state='succeeded', progress=1, "
                        "message='ready', updated_at=%s, lease_until=NULL WHERE j.job_id = "
                        "ANY(%s) AND EXISTS (SELECT 1 FROM cloudvision_maps AS m WHERE "
                        "m.map_id = j.map_id AND m.state = 'ready') RETURNING j.job_id",
                        (now, ids))
            done = {r["job_id"] for r in cur.fetchall()}
            ids = [i for i in ids if i not in done]
            if not ids:
                return []
            cur.execute("UPDATE cloudvision_jobs SET state='failed', message=%s, updated_at=%s,"
                        f" lease_until=NULL WHERE job_id = ANY(%s) RETURNING {_JOB_COLS}",
                        (reason, now, ids))
            jobs = [JobRecord(**r) for r in cur.fetchall()]
            cur.execute("UPDATE cloudvision_maps SET state='failed', message=%s, updated_at=%s "
                        "WHERE map_id = ANY(%s) AND state='ingesting' RETURNING map_id",
                        (reason, now, [j.map_id for j in jobs]))
            failed_maps = [r["map_id"] for r in cur.fetchall()]
        for map_id in failed_maps:
            self._delete_objects(self.blobs.map_prefix(map_id))
        for job in jobs:
            logger.warning("job %s (map %s) failed: %s", job.job_id, job.map_id, reason)
        return jobs

    def renew_leases(self) -> int:
        """Extend the leases of this replica's active jobs; -> how many were renewed."""
        with self._owned_lock:
            ids = list(self._owned)
        if not ids:
            return 0
        with self.db.tx() as cur:
            cur.execute(f"UPDATE cloudvision_jobs SET lease_until={NOW} + %s WHERE job_id = "
                        f"ANY(%s) AND owner=%s AND state IN {_ACTIVE} RETURNING job_id",
                        (self.lease_s, ids, self.owner))
            kept = {r["job_id"] for r in cur.fetchall()}
        with self._owned_lock:
            self._owned.intersection_update(kept | (self._owned - set(ids)))
        return len(kept)

    def _heartbeat_loop(self) -> None:
        interval = max(self.lease_s / 3.0, 0.05)
        while not self._stop.wait(interval):
            try:
                self.renew_leases()
                self.reap_expired_jobs()
            except Exception as exc:  # noqa: BLE001 - keep beating; the next round retries
                if self._stop.is_set():
                    return
                logger.warning("store heartbeat failed: %s", exc)

    # ---------------------------------------------------------------- housekeeping
    def publications(self) -> list[Publication]:
        """Every map's state and published generation (prefix + manifest files), for checks."""
        with self.db.tx() as cur:
            cur.execute("SELECT map_id, state, prefix, manifest FROM cloudvision_maps "
                        "ORDER BY map_id")
            return [Publication(r["map_id"], r["state"], r["prefix"],
                                frozenset(r["manifest"] or {})) for r in cur.fetchall()]

    def check(self, fix: bool = False) -> list[CheckFinding]:
        return check_cloud_store(self, fix=fix)


def _generation(prefix: str) -> str:
    return prefix.rstrip("/").rsplit("/", 1)[-1]


def _tmp_owner(name: str) -> int | None:
    """The PID a temp entry's name ends with (``<what>.<pid>``), or None (older names)."""
    tail = name.rsplit(".", 1)[-1]
    return int(tail) if "." in name and tail.isdigit() else None


def _pid_alive(pid: int | None) -> bool:
    if pid is None or pid == os.getpid():
        return False  # an unknown owner, or an earlier life of this PID: a leftover
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _map_from_row(row: dict) -> MapRecord:
    bounds = row["bounds"]
    return MapRecord(
        map_id=row["map_id"], name=row["name"], state=row["state"],
        created_at=row["created_at"], updated_at=row["updated_at"],
        num_points=row["num_points"], num_images=row["num_images"],
        bounds_min=bounds["min"] if bounds else None, bounds_max=bounds["max"] if bounds else None,
        metadata=row["metadata"] or {}, message=row["message"], size_bytes=row["size_bytes"],
    )


__all__ = ["CloudMapStore", "CloudStoreConfig", "JobLeased"]
