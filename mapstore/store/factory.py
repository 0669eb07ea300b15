"""``open_store(settings)``: the map store the settings select.

``store_backend`` = ``"local"`` (default: ``LocalMapStore(store_dir)``) or ``"cloud"``
(``CloudMapStore``: S3 + PostgreSQL, local cache in ``cache_dir`` or ``<store_dir>/cache``).
Each field is read from ``settings`` when it has it, else from the ``CLOUDVISION_<FIELD>``
environment variable, so deployments can already set them before the server's settings class
declares every field.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

from .base import MapStore

BACKENDS = ("local", "cloud")
_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _field(settings: Any, name: str, environ: Mapping[str, str], default=None):
    value = getattr(settings, name, None)
    if value is None:
        value = environ.get(f"CLOUDVISION_{name.upper()}")
    return default if value is None or value == "" else value


def _bool(name: str, value) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE | _FALSE:
        return text in _TRUE
    raise ValueError(f"CLOUDVISION_{name.upper()}: expected true or false, got {value!r}")


def open_store(settings: Any, environ: Mapping[str, str] | None = None) -> MapStore:
    """The store ``settings`` (and the environment) select; raises ValueError naming the
    setting that is missing or wrong."""
    environ = os.environ if environ is None else environ
    backend = str(_field(settings, "store_backend", environ, "local")).lower()
    store_dir = Path(_field(settings, "store_dir", environ, "cloudvision-store"))
    if backend == "local":
        from .local import LocalMapStore

        return LocalMapStore(store_dir)
    if backend != "cloud":
        raise ValueError(f"CLOUDVISION_STORE_BACKEND: unknown backend {backend!r}; "
                         f"valid: {', '.join(BACKENDS)}")
    from .cloud import CloudMapStore, CloudStoreConfig

    database_url = _field(settings, "database_url", environ)
    bucket = _field(settings, "s3_bucket", environ)
    if not database_url:
        raise ValueError("CLOUDVISION_DATABASE_URL: required with store_backend=cloud, "
                         "e.g. postgresql://cloudvision:secret@db:5432/cloudvision")
    if not bucket:
        raise ValueError("CLOUDVISION_S3_BUCKET: required with store_backend=cloud")
    lease = _field(settings, "job_lease_s", environ, 30.0)
    try:
        lease = float(lease)
    except (TypeError, ValueError):
        raise ValueError(f"CLOUDVISION_JOB_LEASE_S: not a number: {lease!r}") from None
    pool = _field(settings, "db_pool_size", environ, 4)
    try:
        pool = int(pool)
    except (TypeError, ValueError):
        raise ValueError(f"CLOUDVISION_DB_POOL_SIZE: not an integer: {pool!r}") from None
    if pool < 1:
        raise ValueError(f"CLOUDVISION_DB_POOL_SIZE: must be >= 1, got {pool}")
    config = CloudStoreConfig(
        database_url=str(database_url), s3_bucket=str(bucket),
        cache_dir=Path(_field(settings, "cache_dir", environ, store_dir / "cache")),
        s3_endpoint_url=_field(settings, "s3_endpoint_url", environ),
        s3_region=_field(settings, "s3_region", environ),
        s3_key_prefix=str(_field(settings, "s3_key_prefix", environ, "")),
        s3_create_bucket=_bool("s3_create_bucket",
                               _field(settings, "s3_create_bucket", environ, True)),
        job_lease_s=lease, db_pool_size=pool,
    )
    return CloudMapStore(config)
