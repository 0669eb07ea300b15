"""The map store interface: map and job metadata plus the files of published maps.

A backend keeps two things consistent:

- **metadata** (``MapRecord``, ``JobRecord``): the embedded backend uses SQLite, a scale-out
  backend PostgreSQL;
- **files** of each published map (the map format v1 folder and the engine's prepared
  artefacts): a local folder here, object storage (S3) for a scale-out backend.

Publishing is the one atomic step: a map becomes ``ready`` only after all its files are in
place, and deleting removes the metadata first, so no reader ever sees a partial map.
Work in progress happens in a local *staging* folder that the backend hands out and takes back
on ``publish_map``.
"""
from __future__ import annotations

import abc
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

MAP_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"
_ID_RE = re.compile(MAP_ID_PATTERN)

MAP_STATES = ("ingesting", "ready", "failed", "unhealthy")
JOB_STATES = ("queued", "running", "succeeded", "failed")
ACTIVE_JOB_STATES = ("queued", "running")

MAP_SUBDIR = "map"  # the map format v1 folder inside a published map
PREPARED_SUBDIR = "prepared"  # the engine's artefacts (PreparedMap.save)


def is_valid_id(value: str) -> bool:
    """True when ``value`` is a well-formed map or job id (``MAP_ID_PATTERN``)."""
    return isinstance(value, str) and _ID_RE.fullmatch(value) is not None


class StoreError(Exception):
    """Base of the store's errors."""


class MapNotFound(StoreError, KeyError):
    def __init__(self, map_id: str):
        super().__init__(f"map {map_id!r} not found")
        self.map_id = map_id

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class JobNotFound(StoreError, KeyError):
    def __init__(self, job_id: str):
        super().__init__(f"job {job_id!r} not found")
        self.job_id = job_id

    def __str__(self) -> str:
        return self.args[0]


class MapConflict(StoreError):
    """The operation does not fit the map's state (e.g. deleting a map being ingested)."""


@dataclass
class MapRecord:
    map_id: str
    name: str
    state: str
    created_at: float
    updated_at: float
    num_points: int = 0
    num_images: int = 0
    bounds_min: list[float] | None = None
    bounds_max: list[float] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    message: str = ""
    size_bytes: int = 0


@dataclass
class JobRecord:
    job_id: str
    kind: str
    map_id: str
    state: str
    progress: float
    message: str
    created_at: float
    updated_at: float
    source: str = ""  # where the job's input lives (the uploaded archive), to resume it


@dataclass
class MapSummary:
    """What ``publish_map`` records about a map besides its files."""

    num_points: int
    num_images: int
    bounds_min: list[float] | None
    bounds_max: list[float] | None
    metadata: dict[str, Any]


class MapStore(abc.ABC):
    """Map and job metadata plus published map files (see the module docstring)."""

    # ---------------------------------------------------------------- scratch space
    @abc.abstractmethod
    def new_upload_path(self) -> Path:
        """A fresh local temp file path for an incoming upload (not created)."""

    @abc.abstractmethod
    def new_staging_dir(self, map_id: str) -> Path:
        """A fresh, empty local folder in which a map is assembled before ``publish_map``."""

    @abc.abstractmethod
    def clear_staging(self, map_id: str) -> int:
        """Remove this process's local staging folders of ``map_id`` (``staging/<map_id>.*``,
        left by a run that was killed); -> how many were removed. Call it only while no job
        of that map runs here, e.g. before a resumed job makes its new staging folder."""

    # ---------------------------------------------------------------- maps
    @abc.abstractmethod
    def create_map(self, map_id: str, name: str, job: JobRecord) -> MapRecord:
        """Record a new map in state ``ingesting`` together with its ingest job (atomically)."""

    @abc.abstractmethod
    def get_map(self, map_id: str) -> MapRecord:
        """-> the record, or raises ``MapNotFound``."""

    @abc.abstractmethod
    def list_maps(self) -> list[MapRecord]:
        """All maps, oldest first."""

    @abc.abstractmethod
    def publish_map(self, map_id: str, staging: Path, summary: MapSummary) -> MapRecord:
        """Move the staging folder (holding ``map/`` and ``prepared/``) into the store, then mark
        the map ``ready``. The map is visible as ready only after all files are in place."""

    @abc.abstractmethod
    def set_map_state(self, map_id: str, state: str, message: str = "") -> MapRecord:
        """Change a map's state (``failed``, ``unhealthy``) with a reason."""

    @abc.abstractmethod
    def delete_map(self, map_id: str) -> None:
        """Remove the metadata first, then the files. ``MapConflict`` while it is ingesting."""

    @abc.abstractmethod
    def map_folder(self, map_id: str) -> Path:
        """A local folder with the published map (``map/``, ``prepared/``): the store folder
        itself here, a local cache of the object store for a remote backend."""

    # ---------------------------------------------------------------- jobs
    @abc.abstractmethod
    def get_job(self, job_id: str) -> JobRecord:
        """-> the record, or raises ``JobNotFound``."""

    @abc.abstractmethod
    def update_job(
        self, job_id: str, *, state: str | None = None, progress: float | None = None,
        message: str | None = None,
    ) -> JobRecord:
        """Update some fields of a job (and ``updated_at``)."""

    @abc.abstractmethod
    def fail_job_and_map(self, job_id: str, map_id: str, reason: str) -> None:
        """In one transaction: the job ``failed`` and its map ``failed``, both with ``reason``.
        The map changes only while it is ``ingesting``: a job never fails a ready map. Raises
        ``JobNotFound`` when there is no such job."""

    @abc.abstractmethod
    def fail_orphan_maps(self, reason: str) -> list[str]:
        """In one transaction: every ``ingesting`` map that has no queued or running job
        (left so by a kill between a job's end and its map's) becomes ``failed``, with the
        message of its latest failed job, else ``reason``. -> the ids of those maps."""

    @abc.abstractmethod
    def list_jobs(self, states: Iterable[str] | None = None) -> list[JobRecord]:
        """Jobs (in the given states), oldest first."""

    # ---------------------------------------------------------------- housekeeping
    @abc.abstractmethod
    def check(self, fix: bool = False) -> "list[CheckFinding]":
        """Find orphan or partial map folders, leftover temp files and maps whose files are
        missing; with ``fix`` remove the leftovers and mark broken maps ``unhealthy``."""

    def leader_lock_path(self) -> Path | None:
        """A local file whose exclusive ``flock`` elects the one process that runs this store's
        jobs and start-up recovery (``cloudvision_vps.server.services.leader``); ``None`` when jobs
        are coordinated by leases instead, so every process runs the jobs it accepts."""
        return None

    def close(self) -> None:
        """Release connections (optional)."""


@dataclass
class CheckFinding:
    kind: str  # orphan_folder | partial_folder | temp_file | missing_files | unfinished_job
    path: str
    detail: str
    fixed: bool = False
