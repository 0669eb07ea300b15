"""``write_map``: validate, write every file into a temporary sibling folder (hashing as it
goes), write the manifest last, fsync, then rename into place (see ``atomic``)."""
from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

import numpy as np

from . import codec
from . import layout as L
from .atomic import publish, staging_dir
from .model import MapData

log = logging.getLogger(__name__)


class _HashingWriter:
    """A write-only file wrapper that records SHA-256 and size of what passes through."""

    def __init__(self, f):
        self._f = f
        self.sha256 = hashlib.sha256()
        self.size = 0

    def write(self, b) -> int:
        b = bytes(b) if not isinstance(b, bytes) else b
        self._f.write(b)
        self.sha256.update(b)
        self.size += len(b)
        return len(b)


class _FolderWriter:
    """Writes files below ``root`` and remembers their checksums for the manifest."""

    def __init__(self, root: Path):
        self.root = root
        self.files: dict[str, dict] = {}

    def _open(self, rel: str):
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        return open(path, "xb")

    def _finish(self, rel: str, f, h: _HashingWriter) -> None:
        f.flush()
        os.fsync(f.fileno())
        self.files[rel] = {"sha256": h.sha256.hexdigest(), "size": h.size}

    def write_bytes(self, rel: str, data: bytes) -> None:
        with self._open(rel) as f:
            h = _HashingWriter(f)
            h.write(data)
            self._finish(rel, f, h)

    def write_npy(self, rel: str, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        with self._open(rel) as f:
            h = _HashingWriter(f)
            np.lib.format.write_array(h, a, version=(1, 0), allow_pickle=False)
            self._finish(rel, f, h)


def metadata_document(m: MapData) -> dict:
    """The content of metadata.json for a map."""
    return {
        "format_version": L.FORMAT_VERSION,
        "units": L.UNITS,
        "conventions": dict(L.CONVENTIONS),
        "num_points": m.num_points,
        "num_images": m.num_images,
        "num_covis": int(m.covis_indices.shape[0]),
        "has_colors": m.colors is not None,
        "has_intensity": m.intensity is not None,
        "metadata": m.metadata,
    }


def _check_replaceable(dest: Path) -> None:
    """Refuse to replace anything that is not a map folder (or an empty folder)."""
    if dest.is_symlink() or not dest.is_dir():
        raise FileExistsError(f"{dest} exists and is not a folder: refusing to replace it")
    if not (dest / L.MANIFEST).is_file() and any(dest.iterdir()):
        raise FileExistsError(
            f"{dest} exists and is not a map folder (no {L.MANIFEST}): refusing to replace it"
        )


def write_map(map_data: MapData, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write ``map_data`` as a map folder at ``path`` atomically; returns the path.

    The map is validated first (MapFormatError). An existing ``path`` raises FileExistsError
    unless ``overwrite=True``, and even then only a map folder (or an empty folder) is replaced.
    A crash leaves ``path`` absent or with its old content, plus at worst a ``.<name>.tmp-*``
    folder beside it that can be deleted.
    """
    m = map_data
    m.validate()
    dest = Path(path).absolute()
    if dest.exists() or dest.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{dest} already exists (pass overwrite=True to replace it)")
        _check_replaceable(dest)
    with staging_dir(dest, "tmp") as tmp:
        w = _FolderWriter(tmp)
        w.write_npy(L.POINTS, m.points)
        if m.colors is not None:
            w.write_npy(L.COLORS, m.colors)
        if m.intensity is not None:
            w.write_npy(L.INTENSITY, m.intensity)
        w.write_npy(L.COVIS_INDPTR, m.covis_indptr)
        w.write_npy(L.COVIS_INDICES, m.covis_indices)
        (tmp / L.IMAGES_DIR).mkdir()
        for im in m.images:
            w.write_bytes(f"{L.IMAGES_DIR}/{im.file}", bytes(im.data))
        w.write_bytes(L.IMAGES_JSON, codec.dumps({"images": [codec.image_to_json(im) for im in m.images]}))
        w.write_bytes(L.METADATA, codec.dumps(metadata_document(m)))
        manifest = {
            "format": L.FORMAT_NAME,
            "format_version": L.FORMAT_VERSION,
            "files": dict(sorted(w.files.items())),
        }
        # The manifest is written last: a folder with a manifest is complete.
        w.write_bytes(L.MANIFEST, codec.dumps(manifest))
        publish(tmp, dest, replace=overwrite)
    log.info("wrote map %s: %d points, %d images", dest, m.num_points, m.num_images)
    return dest
