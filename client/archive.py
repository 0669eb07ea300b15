"""Packing a map folder into one ZIP file for upload, with the standard library only.

The robot SDK knows nothing of the map format beyond the archive layout that
docs/map-format.md ("Archive") fixes: ``manifest.json`` first, then the files the manifest
lists, sorted; ``.json`` entries deflated, the others stored; fixed timestamps (1980-01-01) and
modes 0644; ZIP64 as needed. So a valid map packs to the same bytes as
``cloudvision_vps.mapstore.format.pack_map`` (tests/client/test_archive.py holds the two equal).
Unlike ``pack_map`` the SDK does not verify the map: the server does all of that when it
unpacks the upload, and answers a broken map with a failed ingest job naming the problem.
Only the manifest's list of files is read, so stray files in the folder are not sent.
"""
from __future__ import annotations

import json
import os
import shutil
import stat
import zipfile
from pathlib import Path

__all__ = ["pack_folder"]

MANIFEST = "manifest.json"
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
_CHUNK = 1 << 20


def _listed_files(folder: Path) -> list[str]:
    """The relative paths the folder's manifest lists, sorted (safe relative paths only)."""
    manifest = folder / MANIFEST
    if not manifest.is_file():
        raise ValueError(f"{folder}: not a map folder (no {MANIFEST})")
    try:
        files = json.loads(manifest.read_text(encoding="utf-8"))["files"]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{manifest}: not a map manifest ({type(exc).__name__}: {exc})") from None
    if not isinstance(files, dict):
        raise ValueError(f"{manifest}: 'files' must be a JSON object")
    for rel in files:
        parts = rel.split("/")
        if (not rel or rel.startswith("/") or "\\" in rel or "\0" in rel or ":" in parts[0]
                or any(part in ("", ".", "..") for part in parts) or rel == MANIFEST):
            raise ValueError(f"{manifest}: unsafe file name {rel!r}")
    return sorted(files)


def _add(zf: zipfile.ZipFile, path: Path, rel: str) -> None:
    info = zipfile.ZipInfo(rel, date_time=_ZIP_EPOCH)
    info.create_system = 3  # Unix, so the mode bits below mean "regular file, rw-r--r--"
    info.external_attr = (stat.S_IFREG | 0o644) << 16
    info.compress_type = zipfile.ZIP_DEFLATED if rel.endswith(".json") else zipfile.ZIP_STORED
    if path.is_symlink() or not path.is_file():
        raise ValueError(f"{path}: listed in {MANIFEST} but not a regular file")
    size = path.stat().st_size
    with open(path, "rb") as src, zf.open(info, "w", force_zip64=size >= 2**31) as out:
        shutil.copyfileobj(src, out, _CHUNK)


def pack_folder(folder: str | os.PathLike, archive: str | os.PathLike) -> Path:
    """Write the map ``folder`` as a ZIP file at ``archive`` (overwritten); returns its path.
    ValueError when the folder is not a map folder or its manifest lists unsafe or missing
    files."""
    root, dest = Path(folder), Path(archive)
    rels = _listed_files(root)
    with open(dest, "wb") as raw, zipfile.ZipFile(raw, "w", allowZip64=True) as zf:
        for rel in [MANIFEST, *rels]:
            _add(zf, root / rel, rel)
    return dest
