"""Local scratch space shared by the store backends: upload files and staging folders.

Both backends receive uploads and assemble maps in local folders before ``publish_map``; only
where a removed folder goes first (a trash folder, named by ``_trash_path``) differs.
"""
from __future__ import annotations

import logging
import os
import secrets
import shutil
import time
from pathlib import Path

from .base import is_valid_id

logger = logging.getLogger(__name__)


def check_id(value: str) -> None:
    """Raise ValueError unless ``value`` is a well-formed map or job id."""
    if not is_valid_id(value):
        raise ValueError(f"invalid id {value!r}: must match [A-Za-z0-9][A-Za-z0-9_-]{{0,63}}")


class LocalScratch:
    """``new_upload_path``, ``new_staging_dir``, ``clear_staging`` and
    ``remove_orphan_uploads`` over ``uploads_dir``
    and ``staging_dir`` (set by the backend); ``_trash_path(name)`` says where a folder is
    moved before it is deleted (a rename first, so a crash never leaves half a folder)."""

    uploads_dir: Path
    staging_dir: Path

    def _trash_path(self, name: str) -> Path:  # pragma: no cover - each backend defines it
        raise NotImplementedError

    def new_upload_path(self) -> Path:
        return self.uploads_dir / f"{secrets.token_hex(12)}.part"

    def new_staging_dir(self, map_id: str) -> Path:
        check_id(map_id)
        path = self.staging_dir / f"{map_id}.{secrets.token_hex(6)}"
        path.mkdir()
        return path

    def clear_staging(self, map_id: str) -> int:
        """Remove the staging folders of ``map_id`` (a killed run's leftovers) -> how many."""
        check_id(map_id)
        removed = 0
        for folder in list(self.staging_dir.glob(f"{map_id}.*")):
            if folder.name.split(".", 1)[0] != map_id:
                continue
            trash = self._trash_path(folder.name)
            try:
                os.replace(folder, trash)
            except FileNotFoundError:
                continue
            shutil.rmtree(trash, ignore_errors=True)
            removed += 1
        if removed:
            logger.info("removed %d leftover staging folder(s) of map %s", removed, map_id)
        return removed

    def remove_orphan_uploads(self, in_use, min_age_s: float, now: float | None = None) -> int:
        """Remove the upload files (``*.part``) that no job uses (``in_use``: their paths) and
        that nothing wrote to for ``min_age_s`` seconds (an upload still arriving, or one
        between its last byte and its job, is younger) -> how many were removed."""
        keep = {os.path.realpath(p) for p in in_use}
        now = time.time() if now is None else now
        removed = 0
        for path in self.uploads_dir.glob("*.part"):
            try:
                if os.path.realpath(path) in keep or now - path.stat().st_mtime < min_age_s:
                    continue
                path.unlink()
            except FileNotFoundError:  # its job ended (or another process swept) meanwhile
                continue
            removed += 1
        if removed:
            logger.info("removed %d orphan upload file(s) older than %.0f s", removed, min_age_s)
        return removed
