"""Service settings (pydantic-settings, environment prefix ``CLOUDVISION_``).

Built by the app factory (or ``get_settings``), never at import. Unknown keyword arguments
are an error (``extra="forbid"``); ``CLOUDVISION_*`` environment variables this class does not
know are shared with other parts of the product (the SDK, the tests), so they are only
reported by ``unknown_env_names`` (the app factory logs a warning naming them).
"""
from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

Role = Literal["robot", "scout", "admin"]


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CLOUDVISION_", extra="forbid")

    store_dir: Path = Field(Path("cloudvision-store"), description="embedded store folder")
    api_keys: dict[str, Role] = Field(
        default_factory=dict, repr=False,
        description='JSON {"<key>": "robot"|"scout"|"admin"}; kept only as hashes at run time',
    )
    api_keys_file: Path | None = Field(None, description="JSON file of the same form")
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)

    max_upload_bytes: int = Field(4 * 2**30, gt=0, description="map archive upload limit")
    max_image_bytes: int = Field(32 * 2**20, gt=0, description="encoded query image limit")
    max_image_pixels: int = Field(4096 * 4096, gt=0, description="decoded image limit (W * H)")
    min_image_side: int = Field(16, ge=1, description="query images: pixels on each side")
    max_image_aspect: float = Field(20.0, ge=1, description="query images: longer / shorter")
    decode_memory_bytes: int = Field(
        256 * 2**20, gt=0, description="memory of the query images being decoded at once "
                                       "(14 bytes per pixel counted); then 503")
    max_inflight: int = Field(8, ge=1, description="localize requests holding a slot (body "
                                                   "received, waiting for or in a worker); "
                                                   "then 503")
    max_pending: int = Field(32, ge=1, description="localize requests inside the server "
                                                   "(reading their body included); then 503 "
                                                   "before the body is read")
    localize_body_timeout_s: float = Field(
        5.0, gt=0, description="a localize body must arrive within this many seconds plus "
                               "its size / localize_min_body_rate; then 408")
    localize_min_body_rate: int = Field(32 * 1024, gt=0,
                                        description="bytes/s a localize body must keep up")
    localize_queue_timeout_s: float = Field(
        10.0, gt=0, description="a localize request waiting longer for a worker gets 503")
    tarpit_after: int = Field(
        20, ge=1, description="invalid localize answers (400/408/413/415/422) one API key "
                              "and client address may get within ~10 s before each next one "
                              "is delayed by tarpit_delay_s (valid requests never are)")
    tarpit_delay_s: float = Field(1.0, ge=0, le=30,
                                  description="delay of a repeat offender's invalid answer; "
                                              "0 = off")
    localize_workers: int = Field(2, ge=1, description="threads running decode + localize")
    ingest_workers: int = Field(1, ge=1, description="threads running ingest jobs")
    workers: int = Field(1, ge=1, description="server processes on one socket (serve --workers); "
                         "each engine then runs cores // workers onnxruntime threads (at least 1) "
                         "unless engine num_threads is set")
    job_poll_s: float = Field(0.5, gt=0, description="how often the embedded store's leader "
                                                     "looks for jobs queued by other processes")
    map_cache_bytes: int = Field(4 * 2**30, gt=0, description="memory budget of loaded maps")
    preload_maps: bool = Field(True, description="load ready maps at start (readyz waits)")
    retry_after_s: int = Field(1, ge=1, description="Retry-After of 503 overloaded")
    orphan_upload_age_s: float = Field(
        3600.0, gt=0, description="an upload file no job uses is removed once this old "
                                  "(at start, then every orphan_sweep_s)")
    orphan_sweep_s: float = Field(600.0, gt=0, description="how often orphan uploads are swept")
    engine: dict[str, Any] = Field(
        default_factory=dict, description="JSON keyword arguments of the engine's EngineConfig")

    # --- map store backend (cloudvision_vps.mapstore.store.factory.open_store)
    store_backend: Literal["local", "cloud"] = Field(
        "local", description="local = folder + SQLite; cloud = S3 files + PostgreSQL metadata")
    database_url: str | None = Field(None, repr=False, description="PostgreSQL URL (cloud)")
    s3_endpoint_url: str | None = Field(None, description="S3-compatible endpoint (cloud)")
    s3_bucket: str | None = Field(None, description="bucket of map files (cloud)")
    s3_region: str | None = Field(None, description="S3 region (cloud)")
    s3_key_prefix: str = Field("", description="key prefix inside the bucket (cloud)")
    s3_create_bucket: bool = Field(True, description="create the bucket if missing (cloud)")
    cache_dir: Path | None = Field(None, description="local cache of remote maps "
                                                     "(default <store_dir>/cache)")
    job_lease_s: float = Field(30.0, gt=0, description="ingest job lease between replicas")
    db_pool_size: int = Field(4, ge=1, description="PostgreSQL connections per replica (cloud)")

    @field_validator("api_keys")
    @classmethod
    def _keys_not_empty(cls, v: dict[str, str]) -> dict[str, str]:
        for key in v:
            if len(key) < 16:
                raise ValueError("every API key must have at least 16 characters")
        return v

    @model_validator(mode="after")
    def _read_keys_file(self) -> "Settings":
        if self.api_keys_file is not None:
            try:
                data = json.loads(Path(self.api_keys_file).read_text())
            except (OSError, ValueError) as exc:
                raise ValueError(f"api_keys_file {self.api_keys_file}: {exc}") from None
            if not isinstance(data, dict) or not all(
                isinstance(k, str) and v in ("robot", "scout", "admin") for k, v in data.items()
            ):
                raise ValueError(f'api_keys_file {self.api_keys_file}: expected {{"<key>": '
                                 '"robot"|"scout"|"admin"}')
            merged = {**self.api_keys, **data}
            self.api_keys = self._keys_not_empty(merged)
        return self


# CLOUDVISION_* variables read by other parts of the product (not typos of ours)
OTHER_ENV_NAMES = {"CLOUDVISION_SHARED", "CLOUDVISION_URL", "CLOUDVISION_API_KEY"}


def unknown_env_names(environ=None) -> list[str]:
    """CLOUDVISION_* variables that are neither settings nor known to other parts."""
    environ = os.environ if environ is None else environ
    known = {f"CLOUDVISION_{name.upper()}" for name in Settings.model_fields} | OTHER_ENV_NAMES
    return sorted(k for k in environ if k.upper().startswith("CLOUDVISION_")
                  and k.upper() not in known)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The settings from the environment, built once on first use."""
    return Settings()
