"""Map and job metadata in PostgreSQL (psycopg 3): the schema and a per-thread connection.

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
    """A psycopg connection per thread (each call runs in its own transaction)."""

    def __init__(self, url: str, connect_timeout_s: float = 10.0):
        if not url:
            raise ValueError("database_url: a PostgreSQL URL is required for the cloud store, "
                             "e.g. postgresql://user:password@host:5432/cloudvision")
        try:
            import psycopg  # noqa: F401
        except ImportError:  # pragma: no cover - depends on the install
            raise StoreError("the cloud store needs psycopg: pip install 'cloudvision[cloud]'") \
                from None
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self._local = threading.local()
        self._all: list = []
        self._lock = threading.Lock()
        self._closed = False
        self._create_schema()

    def __repr__(self) -> str:
        return f"Database({_redact(self.url)!r})"

    def _connection(self):
        import psycopg
        from psycopg.rows import dict_row

        conn = getattr(self._local, "conn", None)
        if conn is not None and not conn.closed and not conn.broken:
            return conn
        if self._closed:
            raise StoreError("the store is closed")
        try:
            conn = psycopg.connect(self.url, row_factory=dict_row, autocommit=False,
                                   connect_timeout=max(1, int(self.connect_timeout_s)))
        except psycopg.OperationalError as exc:
            raise StoreError(f"cannot connect to {_redact(self.url)}: {exc}") from None
        self._local.conn = conn
        with self._lock:
            self._all.append(conn)
        return conn

    @contextmanager
    def tx(self) -> Iterator:
        """A cursor inside one transaction: committed on success, rolled back on error."""
        conn = self._connection()
        with conn.transaction():
            with conn.cursor() as cur:
                yield cur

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
