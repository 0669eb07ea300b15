"""``store check`` for the cloud store: what lost publishes, failed deletes, dead replicas and
interrupted downloads leave behind.

- ``orphan_folder``: objects under ``<map_id>/`` with no map record (a delete whose object
  removal failed), or a local cache folder of a map that is gone;
- ``partial_folder``: objects of a generation the map record does not point at (a publish that
  lost the race or died before its metadata transaction; a failed map's uploads), a local
  staging folder with no active job of this replica;
- ``temp_file``: a local upload no active job uses, a leftover download under ``tmp/``;
- ``missing_files``: a ready map whose published objects are not all there (fixed by marking
  it ``unhealthy``);
- ``unfinished_job``: a queued or running job (reported, not changed).

The check sees the store through ``CheckedCloudStore``: its records API (``publications``
included: where each map's published generation lives; no SQL here), its object store and its
cache folders, so this module imports nothing of ``cloud`` (``CloudMapStore.check`` calls it).
"""
from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Protocol

from .base import ACTIVE_JOB_STATES, CheckFinding, JobRecord, MapRecord
from .s3 import BlobStore

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Publication:
    """Where a map's published files are: ``prefix`` (the generation its record points at,
    None before the first publish) and ``files`` (the relative paths its manifest lists)."""

    map_id: str
    state: str
    prefix: str | None
    files: frozenset[str]


class CheckedCloudStore(Protocol):
    """What the check reads and fixes: the records, the objects, the local cache folders."""

    blobs: BlobStore
    maps_dir: Path
    staging_dir: Path
    uploads_dir: Path
    tmp_dir: Path

    def publications(self) -> list[Publication]: ...

    def list_jobs(self, states: Iterable[str] | None = None) -> list[JobRecord]: ...

    def set_map_state(self, map_id: str, state: str, message: str = "") -> MapRecord: ...


def check_cloud_store(store: CheckedCloudStore, fix: bool = False) -> list[CheckFinding]:
    blobs = store.blobs
    rows = {p.map_id: p for p in store.publications()}
    active = store.list_jobs(ACTIVE_JOB_STATES)
    active_maps = {j.map_id for j in active}
    active_sources = {os.path.realpath(j.source) for j in active if j.source}
    findings: list[tuple[CheckFinding, object]] = []  # (finding, what fix removes)

    for map_id in blobs.list_children(blobs.key_prefix):
        url = f"s3://{blobs.bucket}/{blobs.map_prefix(map_id)}"
        row = rows.get(map_id)
        if row is None:
            findings.append((CheckFinding("orphan_folder", url, "objects of no map record"),
                             blobs.map_prefix(map_id)))
            continue
        for gen in blobs.list_children(blobs.map_prefix(map_id)):
            prefix = f"{blobs.map_prefix(map_id)}{gen}/"
            if prefix == row.prefix and row.state != "failed":
                continue
            if row.state == "ingesting" and map_id in active_maps:
                continue  # a publish in progress
            findings.append((CheckFinding(
                "partial_folder", f"s3://{blobs.bucket}/{prefix}",
                f"generation the {row.state} map does not point at"), prefix))

    for record_id, row in rows.items():
        if row.state != "ready" or not row.prefix:
            continue
        have = {k[len(row.prefix):] for k in blobs.list_keys(row.prefix)}
        missing = sorted(row.files - have)
        if missing:
            finding = CheckFinding(
                "missing_files", f"s3://{blobs.bucket}/{row.prefix}",
                f"{len(missing)} published file(s) missing, e.g. {missing[0]}")
            if fix:
                store.set_map_state(record_id, "unhealthy", finding.detail)
                finding.fixed = True
            findings.append((finding, None))

    for folder in sorted(store.maps_dir.iterdir()):
        row = rows.get(folder.name)
        if row is None or row.state not in ("ready", "unhealthy"):
            findings.append((CheckFinding("orphan_folder", str(folder),
                                          "cached map that is gone or not ready"), folder))
    for folder in sorted(store.staging_dir.iterdir()):
        if folder.name.split(".", 1)[0] not in active_maps:
            findings.append((CheckFinding("partial_folder", str(folder),
                                          "staging folder without an active job"), folder))
    for path in sorted(store.uploads_dir.iterdir()):
        if os.path.realpath(path) not in active_sources:
            findings.append((CheckFinding("temp_file", str(path),
                                          "upload not used by an active job"), path))
    for path in sorted(store.tmp_dir.iterdir()):
        findings.append((CheckFinding("temp_file", str(path), "leftover download"), path))

    for job in active:
        findings.append((CheckFinding(
            "unfinished_job", job.job_id,
            f"{job.kind} job for map {job.map_id} is {job.state}"), None))

    out = []
    for finding, target in findings:
        if fix and target is not None:
            try:
                if isinstance(target, Path):
                    if target.is_dir():
                        shutil.rmtree(target)
                    else:
                        target.unlink()
                else:
                    blobs.delete_prefix(str(target))
                finding.fixed = True
            except Exception as exc:  # noqa: BLE001 - report, keep going
                logger.warning("could not remove %s: %s", finding.path, exc)
        out.append(finding)
    return out
