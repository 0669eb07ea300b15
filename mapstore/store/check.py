"""``store check``: find (and with ``fix`` remove) what an interrupted process leaves behind.

Findings of the local store:

- ``orphan_folder``: a folder under ``maps/`` with no map record;
- ``partial_folder``: a folder under ``maps/`` whose map is not ready (failed, or ingesting
  with no active job), or a staging folder with no active job;
- ``temp_file``: an upload no active job uses, or a leftover under ``trash/``;
- ``missing_files``: a ready map whose ``map/`` or ``prepared/`` folder is gone (fixed by
  marking the map ``unhealthy``);
- ``unfinished_job``: a queued or running job (the server resumes or fails it at start; not
  changed here).

The check sees the store through ``CheckedLocalStore`` (its records API and its folders), so
this module imports nothing of ``local`` (``LocalMapStore.check`` calls it).
"""
from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from typing import Iterable, Protocol

from .base import ACTIVE_JOB_STATES, MAP_SUBDIR, PREPARED_SUBDIR, CheckFinding, JobRecord, MapRecord

logger = logging.getLogger(__name__)


class CheckedLocalStore(Protocol):
    """What the check reads and fixes: ``MapStore`` records and the store's folders."""

    maps_dir: Path
    staging_dir: Path
    uploads_dir: Path
    trash_dir: Path

    def list_maps(self) -> list[MapRecord]: ...

    def list_jobs(self, states: Iterable[str] | None = None) -> list[JobRecord]: ...

    def set_map_state(self, map_id: str, state: str, message: str = "") -> MapRecord: ...


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def check_local_store(store: CheckedLocalStore, fix: bool = False) -> list[CheckFinding]:
    maps = {m.map_id: m for m in store.list_maps()}
    active = store.list_jobs(ACTIVE_JOB_STATES)
    active_maps = {j.map_id for j in active}
    active_sources = {os.path.realpath(j.source) for j in active if j.source}
    findings: list[tuple[CheckFinding, Path | None]] = []

    for folder in sorted(store.maps_dir.iterdir()):
        record = maps.get(folder.name)
        if record is None:
            findings.append((CheckFinding("orphan_folder", str(folder), "no map record"), folder))
        elif record.state == "failed" or (
            record.state == "ingesting" and record.map_id not in active_maps
        ):
            findings.append((CheckFinding(
                "partial_folder", str(folder), f"map is {record.state}, not ready"), folder))

    for folder in sorted(store.staging_dir.iterdir()):
        map_id = folder.name.split(".", 1)[0]
        if map_id not in active_maps:
            findings.append((CheckFinding(
                "partial_folder", str(folder), "staging folder without an active job"), folder))

    for path in sorted(store.uploads_dir.iterdir()):
        if os.path.realpath(path) not in active_sources:
            findings.append((CheckFinding(
                "temp_file", str(path), "upload not used by an active job"), path))
    for path in sorted(store.trash_dir.iterdir()):
        findings.append((CheckFinding("temp_file", str(path), "leftover of a deletion"), path))

    for record in maps.values():
        if record.state != "ready":
            continue
        folder = store.maps_dir / record.map_id
        missing = [s for s in (MAP_SUBDIR, PREPARED_SUBDIR) if not (folder / s).is_dir()]
        if missing:
            finding = CheckFinding("missing_files", str(folder),
                                   f"ready map lacks {', '.join(m + '/' for m in missing)}")
            if fix:
                store.set_map_state(record.map_id, "unhealthy", finding.detail)
                finding.fixed = True
            findings.append((finding, None))

    for job in active:
        findings.append((CheckFinding(
            "unfinished_job", job.job_id,
            f"{job.kind} job for map {job.map_id} is {job.state} (the server resumes or fails "
            "it at start)"), None))

    out = []
    for finding, path in findings:
        if fix and path is not None:
            try:
                _remove(path)
                finding.fixed = True
            except OSError as exc:
                logger.warning("could not remove %s: %s", path, exc)
        out.append(finding)
    return out
