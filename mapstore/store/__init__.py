"""Map storage backends: the ``MapStore`` interface and the embedded default
(``LocalMapStore``: a local folder plus SQLite)."""
from .base import (
    ACTIVE_JOB_STATES,
    JOB_STATES,
    MAP_ID_PATTERN,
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
from .local import LocalMapStore, folder_size

__all__ = [
    "ACTIVE_JOB_STATES", "JOB_STATES", "MAP_ID_PATTERN", "MAP_STATES", "MAP_SUBDIR",
    "PREPARED_SUBDIR", "CheckFinding", "JobNotFound", "JobRecord", "LocalMapStore",
    "MapConflict", "MapNotFound", "MapRecord", "MapStore", "MapSummary", "StoreError",
    "folder_size", "is_valid_id",
]
