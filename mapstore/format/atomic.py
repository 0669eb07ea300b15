"""Atomic publication of a folder: build it in a temporary sibling, fsync, then rename.

A reader of ``dest`` sees the old content or the new one, never a half-written folder. When
``dest`` already exists it is swapped in one step with ``renameat2(RENAME_EXCHANGE)`` where
Linux offers it; elsewhere the old folder is first renamed aside (``.<name>.old-*``), so for a
moment ``dest`` is absent but the old content is never lost before the new one is in place.
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import hashlib
import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterator

log = logging.getLogger(__name__)
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks (map files, uploads, model files)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fsync_dir(path: Path) -> None:
    """Flush a directory entry (after creating/renaming inside it); no-op where unsupported."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fsync_tree(root: Path) -> None:
    """fsync every directory below (and including) ``root``; files are fsynced as written."""
    for dirpath, _dirs, _files in os.walk(root):
        fsync_dir(Path(dirpath))


@contextlib.contextmanager
def staging_dir(dest: Path, tag: str) -> Iterator[Path]:
    """A fresh temporary folder next to ``dest`` (``.<name>.<tag>-*``), removed on error.

    The caller fills it and calls ``publish``; anything left (an error) is deleted.
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.{tag}-", dir=dest.parent))
    try:
        yield tmp
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2); False when unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False  # the kernel or the file system cannot exchange
    raise OSError(err, f"renameat2({a}, {b}, RENAME_EXCHANGE): {os.strerror(err)}")


def publish(tmp: Path, dest: Path, replace: bool) -> None:
    """Move the finished folder ``tmp`` to ``dest`` atomically.

    ``replace=False``: ``dest`` must not exist (FileExistsError). ``replace=True``: an existing
    ``dest`` is replaced and deleted afterwards.
    """
    fsync_tree(tmp)
    if not (dest.exists() or dest.is_symlink()):
        os.rename(tmp, dest)  # atomic; fails if dest appeared meanwhile as a non-empty folder
        fsync_dir(dest.parent)
        return
    if not replace:
        raise FileExistsError(f"{dest} already exists (pass overwrite=True to replace it)")
    if _exchange(tmp, dest):
        fsync_dir(dest.parent)
        shutil.rmtree(tmp)  # now holds the old content
        return
    old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old-", dir=dest.parent))
    os.rmdir(old)
    os.rename(dest, old)
    try:
        os.rename(tmp, dest)
    except BaseException:
        os.rename(old, dest)  # put the old content back
        raise
    fsync_dir(dest.parent)
    shutil.rmtree(old, ignore_errors=True)
    log.debug("replaced %s (two-step rename)", dest)
