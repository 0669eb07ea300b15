"""Checksums of a published map's files, checked when the server loads the map.

- ``map/`` (format v1) carries its own ``manifest.json`` of SHA-256 per file:
  ``cloudvision_vps.mapstore.format.verify_map`` checks it and the content.
- ``prepared/`` (the engine's artefacts, ``PreparedMap.save``) has no checksums of its own, so
  the ingest job writes ``prepared.sha256.json`` beside it (``write_prepared_checksums``)
  after saving and before publishing; ``verify_published`` checks it. It also records
  ``map/manifest.json``, so a damaged manifest is named as such (not as the file whose
  listed checksum it no longer matches).

A map ingested before the server wrote ``prepared.sha256.json`` still loads: its prepared files
are then checked only by the engine's own loader (a warning is logged).
"""
from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

from cloudvision_vps.mapstore.format.atomic import file_sha256
from cloudvision_vps.mapstore.store import MAP_SUBDIR, PREPARED_SUBDIR

from .redact import public_reason

logger = logging.getLogger(__name__)

PREPARED_CHECKSUMS = "prepared.sha256.json"  # in the published map folder, beside prepared/
_FORMAT = "cloudvision-prepared-checksums"
_MAP_MANIFEST = f"{MAP_SUBDIR}/manifest.json"
_HEX64 = re.compile(r"\b([0-9a-f]{12})[0-9a-f]{52}\b")
_VERSION = 1


def _files_below(folder: Path) -> list[Path]:
    out = []
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        out += [Path(root) / n for n in sorted(names)]
    return out


def write_prepared_checksums(map_folder: Path) -> Path:
    """Write ``<map_folder>/prepared.sha256.json``: size + SHA-256 of every file below
    ``<map_folder>/prepared/`` and of ``map/manifest.json``. -> the file written."""
    map_folder = Path(map_folder)
    prepared = map_folder / PREPARED_SUBDIR
    if not prepared.is_dir():
        raise FileNotFoundError(f"{prepared}: no prepared folder to checksum")
    files = {}
    for path in [map_folder / MAP_SUBDIR / "manifest.json", *_files_below(prepared)]:
        if path.is_symlink():
            raise ValueError(f"{path}: prepared artefacts must be regular files, not links")
        rel = path.relative_to(map_folder).as_posix()
        files[rel] = {"size": path.stat().st_size, "sha256": file_sha256(path)}
    target = map_folder / PREPARED_CHECKSUMS
    tmp = target.with_suffix(".tmp")
    tmp.write_text(json.dumps({"format": _FORMAT, "version": _VERSION, "files": files},
                              indent=1, sort_keys=True))
    os.replace(tmp, target)
    return target


def _prepared_problems(map_folder: Path) -> list[str]:
    doc_path = map_folder / PREPARED_CHECKSUMS
    if not doc_path.is_file():
        logger.warning("%s has no %s (ingested by an older server): prepared files not "
                       "checksummed", map_folder, PREPARED_CHECKSUMS)
        return []
    try:
        doc = json.loads(doc_path.read_text())
        files = doc["files"]
        if doc.get("format") != _FORMAT or doc.get("version") != _VERSION \
                or not isinstance(files, dict):
            raise ValueError("unknown format")
        entries = {str(rel): (int(e["size"]), str(e["sha256"])) for rel, e in files.items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return [f"{PREPARED_CHECKSUMS}: unreadable ({type(exc).__name__})"]
    problems = []
    root = map_folder.resolve()
    for rel, (size, sha) in sorted(entries.items()):
        path = map_folder / rel
        if not (rel.startswith(PREPARED_SUBDIR + "/") or rel == _MAP_MANIFEST) \
                or not path.resolve().is_relative_to(root):
            problems.append(f"{PREPARED_CHECKSUMS}: lists an unsafe path")
            continue
        if not path.is_file():
            problems.append(f"{rel}: missing file (listed in {PREPARED_CHECKSUMS})")
        elif path.stat().st_size != size:
            problems.append(f"{rel}: size mismatch ({path.stat().st_size} bytes, "
                            f"{PREPARED_CHECKSUMS} says {size})")
        elif file_sha256(path) != sha:
            problems.append(f"{rel}: checksum mismatch (sha256 differs from "
                            f"{PREPARED_CHECKSUMS})")
    for path in _files_below(map_folder / PREPARED_SUBDIR):
        rel = path.relative_to(map_folder).as_posix()
        if rel not in entries:
            problems.append(f"{rel}: not listed in {PREPARED_CHECKSUMS}")
    return problems


def verify_published(map_folder: Path) -> list[str]:
    """Every problem of a published map folder (``map/`` + ``prepared/``) as
    ``"<file>: <problem>"`` with paths relative to the folder ([] = all files verify).
    Reads and hashes every file: call once per load, never per request."""
    from cloudvision_vps.mapstore.format import verify_map

    map_folder = Path(map_folder)
    names = {map_folder / MAP_SUBDIR: MAP_SUBDIR, map_folder: "."}
    ours = _prepared_problems(map_folder)
    theirs = []
    for problem in verify_map(map_folder / MAP_SUBDIR):
        text = _HEX64.sub(r"\1...", public_reason(problem, names))
        theirs.append(text if text.startswith(MAP_SUBDIR) else f"{MAP_SUBDIR}/{text}")
    # a damaged manifest.json comes first: it explains the mismatches verify_map reports
    first = [p for p in ours if p.startswith(_MAP_MANIFEST + ":")]
    return first + theirs + [p for p in ours if p not in first]
