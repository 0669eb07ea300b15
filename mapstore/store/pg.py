"""Map and job metadata in PostgreSQL (psycopg 3): the schema and a small connection pool.

Tables (created when missing, in the connection's search path)::

    cloudvision_maps   one row per map; ``prefix`` + ``manifest`` point at its published files
    cloudvision_jobs   one row per job; ``owner`` + ``lease_until`` say which replica runs it

Lease times are the database server's clock (``clock_timestamp()``), so replicas whose clocks
disagree still agree on whether a lease has run out. ``psycopg`` is imported only here, when a
``Database`` is built.
"""
from __future__ import annotations

import logging
import threading
from contextlib import contextmanager
from typing import Iterator

from .base import StoreError

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
NOW = "extract(epoch from clock_timestamp())"  # seconds, database clock
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS cloudvision_schema (version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS cloudvision_maps (
    map_id TEXT PRIMARY KEY, name TEXT NOT NULL, state TEXT NOT NULL,
    created_at DOUBLE PRECISION NOT NULL, updated_at DOUBLE PRECISION NOT NULL,
    num_points BIGINT NOT NULL DEFAULT 0, num_images BIGINT NOT NULL DEFAULT 0,
    bounds JSONB, metadata JSONB NOT NULL DEFAULT '{{}}', message TEXT NOT NULL DEFAULT '',
    size_bytes BIGINT NOT NULL DEFAULT 0,
    prefix TEXT, manifest JSONB
);
CREATE TABLE IF NOT EXISTS cloudvision_jobs (
    job_id TEXT PRIMARY KEY, kind TEXT NOT NULL, map_id TEXT NOT NULL, state TEXT NOT NULL,
    progress DOUBLE PRECISION NOT NULL DEFAULT 0, message TEXT NOT NULL DEFAULT '',
    created_at DOUBLE PRECISION NOT NULL, updated_at DOUBLE PRECISION NOT NULL,
    source TEXT NOT NULL DEFAULT '',
    owner TEXT, lease_until DOUBLE PRECISION
);
CREATE INDEX IF NOT EXISTS cloudvision_jobs_state ON cloudvision_jobs (state);
"""
_LOCK_ID = 0x0C10D5  # advisory lock serialising schema creation across replicas


class Database:
    """A small pool of psycopg connections shared by all threads (``psycopg_pool``), at most
    ``pool_size`` per replica; each ``tx()`` runs in its own transaction. Without
    ``psycopg_pool`` installed it falls back to one connection per thread (logged)."""

    def __init__(self, url: str, connect_timeout_s: float = 10.0, pool_size: int = 4,
                 pool_timeout_s: float = 30.0):
        if not url:
            raise ValueError("database_url: a PostgreSQL URL is required for the cloud store, "
                             "e.g. postgresql://user:password@host:5432/cloudvision")
        if int(pool_size) < 1:
            raise ValueError(f"db_pool_size must be >= 1, got {pool_size}")
        try:
            import psycopg  # noqa: F401
        except ImportError:  # pragma: no cover - depends on the install
            raise StoreError("the cloud store needs psycopg: pip install 'cloudvision-vps[cloud]'") \
                from None
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.pool_size = int(pool_size)
        self.pool_timeout_s = float(pool_timeout_s)
        self._local = threading.local()
        self._all: list = []
        self._lock = threading.Lock()
        self._closed = False
        self._pool = self._open_pool()
        try:
            self._create_schema()
        except BaseException:
            self.close()
            raise

    def __repr__(self) -> str:
        return f"Database({_redact(self.url)!r})"

    def _connect_kwargs(self) -> dict:
        from psycopg.rows import dict_row

        return {"row_factory": dict_row, "autocommit": False,
                "connect_timeout": max(1, int(self.connect_timeout_s))}

    def _open_pool(self):
        try:
            from psycopg_pool import ConnectionPool, PoolTimeout
        except ImportError:
            logger.warning("psycopg_pool is not installed: one PostgreSQL connection per "
                           "thread (pip install 'cloudvision-vps[cloud]')")
            return None
        pool = ConnectionPool(self.url, min_size=1, max_size=self.pool_size,
                              kwargs=self._connect_kwargs(), timeout=self.pool_timeout_s,
                              check=ConnectionPool.check_connection, open=False,
                              name="cloudvision")
        try:
            pool.open(wait=True, timeout=max(1.0, self.connect_timeout_s))
        except PoolTimeout:
            pool.close()
            raise StoreError(f"cannot connect to {_redact(self.url)} within "
                             f"{self.connect_timeout_s:.0f} s") from None
        return pool

    def _thread_connection(self):
        import psycopg

        conn = getattr(self._local, "conn", None)
        if conn is not None and not conn.closed and not conn.broken:
            return conn
        try:
            conn = psycopg.connect(self.url, **self._connect_kwargs())
        except psycopg.OperationalError as exc:
            raise StoreError(f"cannot connect to {_redact(self.url)}: {exc}") from None
        self._local.conn = conn
        with self._lock:
            self._all.append(conn)
        return conn

    @contextmanager
    def _connection(self) -> Iterator:
        if self._closed:
            raise StoreError("the store is closed")
        if self._pool is None:
            yield self._thread_connection()
            return
        from psycopg_pool import PoolTimeout

        try:
            cm = self._pool.connection()
            conn = cm.__enter__()
        except PoolTimeout:
            raise StoreError(f"no free connection to {_redact(self.url)} within "
                             f"{self.pool_timeout_s:.0f} s ({self.pool_size} in the pool)") \
                from None
        try:
            yield conn
        except BaseException as exc:
            cm.__exit__(type(exc), exc, exc.__traceback__)
            raise
        cm.__exit__(None, None, None)

    @contextmanager
    def tx(self) -> Iterator:
        """A cursor inside one transaction: committed on success, rolled back on error."""
        with self._connection() as conn:
            with conn.transaction():
                with conn.cursor() as cur:
                    yield cur

    @property
    def open_connections(self) -> int:
        """Connections this object holds now (pool size, or per-thread connections)."""
        if self._pool is not None:
            return int(self._pool.get_stats().get("pool_size", 0))
        with self._lock:
            return sum(1 for c in self._all if not c.closed)

    def _create_schema(self) -> None:
        with self.tx() as cur:
            cur.execute("SELECT pg_advisory_xact_lock(%s)", (_LOCK_ID,))
            cur.execute(_SCHEMA)
            cur.execute("SELECT version FROM cloudvision_schema")
            row = cur.fetchone()
            if row is None:
                cur.execute("INSERT INTO cloudvision_schema (version) VALUES (%s)",
                            (SCHEMA_VERSION,))
            elif row["version"] != SCHEMA_VERSION:
                raise StoreError(f"{_redact(self.url)}: schema version {row['version']}, this "
                                 f"build reads {SCHEMA_VERSION}")

    def close(self) -> None:
        self._closed = True
        pool, self._pool = getattr(self, "_pool", None), None
        if pool is not None:
            try:
                pool.close()
            except Exception:  # noqa: BLE001 - closing must not fail
                pass
        with self._lock:
            conns, self._all = self._all, []
        for conn in conns:
            try:
                conn.close()
            except Exception:  # noqa: BLE001 - closing must not fail
                pass


def _redact(url: str) -> str:
    """The URL without its password."""
    head, sep, tail = url.partition("@")
    if not sep or ":" not in head.split("//", 1)[-1]:
        return url
    scheme, _, userpass = head.rpartition("//")
    user = userpass.split(":", 1)[0]
    return f"{scheme}//{user}:***@{tail}"
