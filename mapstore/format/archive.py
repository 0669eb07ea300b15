"""Single-file ZIP archive of a map folder, for upload: ``pack_map`` and ``unpack_map``.

``unpack_map`` treats the archive as hostile: every entry name, type, size and ratio is checked
against the rules below and against the archive's own manifest before a byte is extracted,
extraction happens in a temporary folder that is verified with the reader and then renamed
into place; on any problem MapFormatError is raised and nothing is left at the destination.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path

from . import layout as L
from .atomic import fsync_dir, publish, staging_dir
from .errors import MapFormatError
from .reader import read_map_metadata, verify_map
from .writer import _check_replaceable

log = logging.getLogger(__name__)

DEFAULT_MAX_TOTAL_BYTES = 8 * 2**30  # sum of the uncompressed sizes
DEFAULT_MAX_FILES = 100_000
DEFAULT_MAX_RATIO = 100.0  # uncompressed / compressed, for entries larger than RATIO_MIN_BYTES
RATIO_MIN_BYTES = 1 << 20
_CHUNK = 1 << 20
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # fixed timestamps: the same map packs to the same bytes


def pack_map(folder: str | os.PathLike, archive_path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Pack the map folder into one ZIP file (atomically: temporary file + rename).

    The folder is verified first (checksums included); MapFormatError names its first problems.
    Entries sit at the archive root, manifest.json first; JSON files are deflated, arrays and
    images stored (images are already compressed; stored arrays keep unpacking fast and the
    ratio check strict). An existing archive raises FileExistsError unless ``overwrite``.
    """
    root = Path(folder)
    problems = verify_map(root)
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise MapFormatError(str(root), "cannot pack an invalid map: " + "; ".join(problems[:3]) + more)
    files = read_map_metadata(root).files
    dest = Path(archive_path).absolute()
    if (dest.exists() or dest.is_symlink()) and not overwrite:
        raise FileExistsError(f"{dest} already exists (pass overwrite=True to replace it)")
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.tmp-", dir=dest.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as raw:
            with zipfile.ZipFile(raw, "w", allowZip64=True) as zf:
                for rel in [L.MANIFEST, *sorted(files)]:
                    _add(zf, root / rel, rel)
            raw.flush()
            os.fsync(raw.fileno())
        os.replace(tmp, dest)
        fsync_dir(dest.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    log.info("packed %s into %s (%d bytes)", root, dest, dest.stat().st_size)
    return dest


def _add(zf: zipfile.ZipFile, path: Path, rel: str) -> None:
    info = zipfile.ZipInfo(rel, date_time=_ZIP_EPOCH)
    info.create_system = 3  # Unix, so the mode bits below mean "regular file, rw-r--r--"
    info.external_attr = (stat.S_IFREG | 0o644) << 16
    info.compress_type = zipfile.ZIP_DEFLATED if rel.endswith(".json") else zipfile.ZIP_STORED
    size = path.stat().st_size
    with open(path, "rb") as src, zf.open(info, "w", force_zip64=size >= 2**31) as out:
        shutil.copyfileobj(src, out, _CHUNK)


# ----------------------------------------------------------------------------- unpack


def _entry_problem(info: zipfile.ZipInfo) -> str | None:
    """Why a ZIP entry may not be extracted, or None."""
    name = info.filename
    if info.orig_filename != name:
        return f"entry name {info.orig_filename!r} contains a NUL byte or a path separator zipfile rewrites"
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return f"entry {name!r} has an absolute path"
    if any(part == ".." for part in name.replace("\\", "/").split("/")):
        return f"entry {name!r} climbs out of the folder ('..')"
    mode = info.external_attr >> 16
    kind = stat.S_IFMT(mode)
    if kind == stat.S_IFLNK:
        return f"entry {name!r} is a symbolic link"
    if kind not in (0, stat.S_IFREG, stat.S_IFDIR):
        return f"entry {name!r} is not a regular file (mode {oct(mode)})"
    if info.flag_bits & 0x1:
        return f"entry {name!r} is encrypted"
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        return f"entry {name!r} uses compression method {info.compress_type} (only stored and deflated)"
    problem = L.path_problem(name[:-1] if info.is_dir() else name)
    if problem:
        return f"entry {name!r}: {problem}"
    return None


def _check_entries(zf: zipfile.ZipFile, where: str, max_total_bytes: int, max_files: int,
                   max_ratio: float) -> list[zipfile.ZipInfo]:
    infos = zf.infolist()
    if len(infos) > max_files:
        raise MapFormatError(where, f"holds {len(infos)} entries, more than max_files = {max_files}")
    for info in infos:
        problem = _entry_problem(info)
        if problem:
            raise MapFormatError(where, problem)
    files = [i for i in infos if not i.is_dir()]
    problem = L.collision_problem([i.filename for i in files])
    if problem:
        raise MapFormatError(where, f"entries: {problem}")
    total = sum(i.file_size for i in files)
    if total > max_total_bytes:
        raise MapFormatError(
            where, f"declares {total} uncompressed bytes, more than max_total_bytes = {max_total_bytes}"
        )
    for i in files:
        if i.file_size > RATIO_MIN_BYTES and i.file_size > max_ratio * max(i.compress_size, 1):
            ratio = i.file_size / max(i.compress_size, 1)
            raise MapFormatError(
                where, f"entry {i.filename!r} expands {ratio:.0f}x ({i.compress_size} -> "
                f"{i.file_size} bytes), more than max_ratio = {max_ratio:g} (zip bomb?)"
            )
    return files


def _check_against_manifest(zf: zipfile.ZipFile, files: list[zipfile.ZipInfo], where: str) -> None:
    """The entries must be exactly manifest.json plus the files it lists, with its sizes."""
    by_name = {i.filename: i for i in files}
    info = by_name.get(L.MANIFEST)
    if info is None:
        raise MapFormatError(where, f"has no {L.MANIFEST} at its root")
    if info.file_size > L.MAX_JSON_BYTES:
        raise MapFormatError(where, f"{L.MANIFEST} is larger than {L.MAX_JSON_BYTES} bytes")
    try:
        listed = json.loads(zf.read(info).decode("utf-8"))["files"]
        sizes = {rel: int(e["size"]) for rel, e in listed.items()}
    except (ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile) as exc:
        raise MapFormatError(where, f"{L.MANIFEST} is unreadable: {exc!r}") from None
    except RecursionError:
        raise MapFormatError(where, f"{L.MANIFEST} is unreadable: nested too deeply") from None
    for name, i in by_name.items():
        if name == L.MANIFEST:
            continue
        if name not in sizes:
            raise MapFormatError(where, f"entry {name!r} is not listed in {L.MANIFEST}")
        if i.file_size != sizes[name]:
            raise MapFormatError(
                where, f"entry {name!r} declares {i.file_size} bytes, {L.MANIFEST} says {sizes[name]}"
            )
    missing = sorted(set(sizes) - set(by_name))
    if missing:
        raise MapFormatError(where, f"lacks {missing[:3]} listed in {L.MANIFEST}")


def _extract(zf: zipfile.ZipFile, info: zipfile.ZipInfo, root: Path, where: str, budget: list[int]) -> None:
    target = root / info.filename
    if not target.resolve().is_relative_to(root.resolve()):  # defence in depth
        raise MapFormatError(where, f"entry {info.filename!r} would land outside the folder")
    target.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0)
    written = 0
    with zf.open(info) as src, os.fdopen(os.open(target, flags, 0o644), "wb") as out:
        while chunk := src.read(_CHUNK):
            written += len(chunk)
            budget[0] -= len(chunk)
            if written > info.file_size:
                raise MapFormatError(where, f"entry {info.filename!r} decompresses to more than its declared {info.file_size} bytes")
            if budget[0] < 0:
                raise MapFormatError(where, "decompresses to more than max_total_bytes")
            out.write(chunk)
        out.flush()
        os.fsync(out.fileno())
    if written != info.file_size:
        raise MapFormatError(where, f"entry {info.filename!r} holds {written} bytes, declares {info.file_size}")


def unpack_map(
    archive_path: str | os.PathLike,
    dest_folder: str | os.PathLike,
    max_total_bytes: int = DEFAULT_MAX_TOTAL_BYTES,
    max_files: int = DEFAULT_MAX_FILES,
    max_ratio: float = DEFAULT_MAX_RATIO,
    overwrite: bool = False,
) -> Path:
    """Unpack a map archive into ``dest_folder`` (which must not exist unless ``overwrite``),
    verify it with the reader (checksums included), and return the folder.

    Refused with MapFormatError, leaving nothing at ``dest_folder``: unsafe entry names
    (``..``, absolute, backslashes, drive letters, NUL), symbolic links and other non-regular
    entries, duplicate or case-colliding names, encrypted entries, methods other than stored
    and deflated, more than ``max_files`` entries, more than ``max_total_bytes`` declared or
    actually decompressed, an entry over 1 MiB expanding more than ``max_ratio`` times, entries
    not matching the archive's manifest, and any content the reader rejects.
    """
    src = Path(archive_path)
    where = str(src)
    dest = Path(dest_folder).absolute()
    if dest.exists() or dest.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{dest} already exists (pass overwrite=True to replace it)")
        _check_replaceable(dest)
    try:
        zf = zipfile.ZipFile(src)
    except FileNotFoundError:
        raise MapFormatError(where, "archive not found") from None
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise MapFormatError(where, f"not a readable ZIP archive: {exc}") from None
    with zf, staging_dir(dest, "unpack") as tmp:
        files = _check_entries(zf, where, max_total_bytes, max_files, max_ratio)
        _check_against_manifest(zf, files, where)
        budget = [max_total_bytes]
        try:
            for info in files:
                _extract(zf, info, tmp, where, budget)
        except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
            if isinstance(exc, MapFormatError):
                raise
            raise MapFormatError(where, f"damaged archive: {exc}") from None
        problems = verify_map(tmp)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise MapFormatError(where, f"invalid map inside: {problems[0]}{more}")
        publish(tmp, dest, replace=overwrite)
    log.info("unpacked %s into %s", src, dest)
    return dest
