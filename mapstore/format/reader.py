"""Reading and checking map folders: ``read_map``, ``read_map_metadata``, ``verify_map``."""
from __future__ import annotations

import logging
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import codec
from .atomic import file_sha256
from . import layout as L
from .errors import MapFormatError
from .model import DatabaseImage, MapData, check_image_data

log = logging.getLogger(__name__)
_SHA256 = re.compile(r"[0-9a-f]{64}")
_METADATA_KEYS = {
    "format_version", "units", "conventions", "num_points", "num_images", "num_covis",
    "has_colors", "has_intensity", "metadata",
}


@dataclass(frozen=True)
class MapInfo:
    """What manifest.json and metadata.json say about a map (no arrays, no images)."""

    path: Path
    format_version: int
    num_points: int
    num_images: int
    num_covis: int
    has_colors: bool
    has_intensity: bool
    files: dict  # relative path -> {"sha256": hex, "size": bytes}, manifest.json excluded
    metadata: dict  # MapData.metadata: "source", "build", ...

    @property
    def total_bytes(self) -> int:
        """Sum of the sizes of the files the manifest lists."""
        return sum(f["size"] for f in self.files.values())


# ----------------------------------------------------------------------------- manifest


def _read_manifest(root: Path) -> dict[str, dict]:
    if not root.is_dir():
        raise MapFormatError(str(root), "not a map folder (missing or not a directory)")
    doc = codec.read_json(root / L.MANIFEST, L.MANIFEST)
    codec.expect_keys(doc, L.MANIFEST, "manifest", {"format", "format_version", "files"})
    if doc["format"] != L.FORMAT_NAME:
        raise MapFormatError(L.MANIFEST, f"format is {doc['format']!r}, expected {L.FORMAT_NAME!r}")
    _check_version(doc["format_version"], L.MANIFEST)
    files = doc["files"]
    if not isinstance(files, dict):
        raise MapFormatError(L.MANIFEST, "files must be a JSON object")
    for rel, entry in files.items():
        problem = L.path_problem(rel)
        if problem:
            raise MapFormatError(L.MANIFEST, f"lists an unsafe path: {problem}")
        if rel == L.MANIFEST:
            raise MapFormatError(L.MANIFEST, "must not list itself")
        codec.expect_keys(entry, L.MANIFEST, f"files[{rel!r}]", {"sha256", "size"})
        if not isinstance(entry["sha256"], str) or not _SHA256.fullmatch(entry["sha256"]):
            raise MapFormatError(L.MANIFEST, f"files[{rel!r}].sha256 is not 64 lowercase hex digits")
        size = entry["size"]
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            raise MapFormatError(L.MANIFEST, f"files[{rel!r}].size must be an integer >= 0")
    problem = L.collision_problem(list(files))
    if problem:
        raise MapFormatError(L.MANIFEST, problem)
    for rel in L.REQUIRED_FILES:
        if rel not in files:
            raise MapFormatError(L.MANIFEST, f"does not list the required file {rel}")
    allowed = set(L.REQUIRED_FILES) | set(L.OPTIONAL_FILES)
    for rel in files:
        if rel not in allowed and not rel.startswith(L.IMAGES_DIR + "/"):
            raise MapFormatError(L.MANIFEST, f"lists {rel!r}, which is not part of format v1")
    return files


def _check_version(v, file: str) -> None:
    if isinstance(v, bool) or not isinstance(v, int):
        raise MapFormatError(file, f"format_version must be an integer, got {v!r}")
    if v not in L.SUPPORTED_VERSIONS:
        raise MapFormatError(
            file, f"unknown format version {v} (this reader supports {list(L.SUPPORTED_VERSIONS)})"
        )


def _file_problem(root: Path, rel: str, entry: dict, verify: bool) -> MapFormatError | None:
    """Existence, type, size and (``verify``) SHA-256 of one listed file."""
    path = root / rel
    try:
        st = path.lstat()
    except FileNotFoundError:
        return MapFormatError(rel, "missing file (listed in manifest.json)")
    except OSError as exc:
        return MapFormatError(rel, f"cannot be read: {exc}")
    if stat.S_ISLNK(st.st_mode):
        return MapFormatError(rel, "is a symbolic link (map files must be regular files)")
    if not stat.S_ISREG(st.st_mode):
        return MapFormatError(rel, "is not a regular file")
    if not path.resolve().is_relative_to(root.resolve()):
        return MapFormatError(rel, "lies outside the map folder (through a symbolic link)")
    if st.st_size != entry["size"]:
        return MapFormatError(
            rel, f"size is {st.st_size} bytes, manifest.json says {entry['size']} (truncated or altered)"
        )
    if verify:
        digest = file_sha256(path)
        if digest != entry["sha256"]:
            return MapFormatError(
                rel, f"checksum mismatch: sha256 is {digest}, manifest.json says {entry['sha256']}"
            )
    return None


def _unlisted_files(root: Path, files: dict) -> list[str]:
    out = []
    for dirpath, dirs, names in os.walk(root):
        dirs.sort()
        for n in sorted(names):
            rel = (Path(dirpath) / n).relative_to(root).as_posix()
            if rel != L.MANIFEST and rel not in files:
                out.append(rel)
    return out


# ----------------------------------------------------------------------------- metadata


def _read_metadata(root: Path) -> dict:
    doc = codec.read_json(root / L.METADATA, L.METADATA)
    codec.expect_keys(doc, L.METADATA, "metadata.json", _METADATA_KEYS)
    _check_version(doc["format_version"], L.METADATA)
    if doc["units"] != L.UNITS:
        raise MapFormatError(L.METADATA, f"units are {doc['units']!r}, expected {L.UNITS!r}")
    if doc["conventions"] != L.CONVENTIONS:
        raise MapFormatError(
            L.METADATA, f"conventions are {doc['conventions']!r}, expected {L.CONVENTIONS!r}"
        )
    for k in ("num_points", "num_images", "num_covis"):
        v = doc[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise MapFormatError(L.METADATA, f"{k} must be an integer >= 0, got {v!r}")
    for k in ("has_colors", "has_intensity"):
        if not isinstance(doc[k], bool):
            raise MapFormatError(L.METADATA, f"{k} must be true or false, got {doc[k]!r}")
    if not isinstance(doc["metadata"], dict):
        raise MapFormatError(L.METADATA, "metadata must be a JSON object")
    return doc


def read_map_metadata(path: str | os.PathLike) -> MapInfo:
    """Read only manifest.json and metadata.json (fast: no arrays, no images, no checksums)."""
    root = Path(path)
    files = _read_manifest(root)
    doc = _read_metadata(root)
    return MapInfo(
        path=root, format_version=doc["format_version"], num_points=doc["num_points"],
        num_images=doc["num_images"], num_covis=doc["num_covis"], has_colors=doc["has_colors"],
        has_intensity=doc["has_intensity"], files=files, metadata=doc["metadata"],
    )


# ----------------------------------------------------------------------------- read


def read_map(path: str | os.PathLike, verify: bool = True, load_images: bool = True) -> MapData:
    """Read and validate a map folder; raises MapFormatError naming the file and the problem.

    ``verify``: check every file's SHA-256 against the manifest (sizes are always checked).
    ``load_images=False``: leave ``DatabaseImage.data`` empty (``b""``) and skip image checks.
    """
    root = Path(path)
    files = _read_manifest(root)
    for rel in sorted(files):
        err = _file_problem(root, rel, files[rel], verify)
        if err:
            raise err
    return _read_content(root, files, load_images)


def _read_content(root: Path, files: dict, load_images: bool) -> MapData:
    doc = _read_metadata(root)
    points = codec.read_npy(root / L.POINTS, L.POINTS, np.float32, (None, 3))
    n = points.shape[0]
    _expect_count(doc["num_points"], n, "num_points", L.POINTS)
    colors = intensity = None
    for rel, flag in ((L.COLORS, "has_colors"), (L.INTENSITY, "has_intensity")):
        if doc[flag] != (rel in files):
            raise MapFormatError(
                L.METADATA, f"{flag} is {str(doc[flag]).lower()} but manifest.json "
                f"{'lists' if rel in files else 'does not list'} {rel}"
            )
    if doc["has_colors"]:
        colors = codec.read_npy(root / L.COLORS, L.COLORS, np.uint8, (n, 3))
    if doc["has_intensity"]:
        intensity = codec.read_npy(root / L.INTENSITY, L.INTENSITY, np.float32, (n,))
    images = _read_images(root, files, load_images)
    _expect_count(doc["num_images"], len(images), "num_images", L.IMAGES_JSON)
    indptr = codec.read_npy(root / L.COVIS_INDPTR, L.COVIS_INDPTR, np.int64, (len(images) + 1,))
    indices = codec.read_npy(root / L.COVIS_INDICES, L.COVIS_INDICES, np.int32, (None,))
    _expect_count(doc["num_covis"], indices.shape[0], "num_covis", L.COVIS_INDICES)
    m = MapData(points, images, indptr, indices, colors, intensity, doc["metadata"])
    m.validate(check_images=False)  # image data were checked while reading
    return m


def _expect_count(declared: int, actual: int, key: str, file: str) -> None:
    if declared != actual:
        raise MapFormatError(file, f"holds {actual} entries but metadata.json says {key} = {declared}")


def _read_images(root: Path, files: dict, load_images: bool) -> list[DatabaseImage]:
    doc = codec.read_json(root / L.IMAGES_JSON, L.IMAGES_JSON)
    codec.expect_keys(doc, L.IMAGES_JSON, "images.json", {"images"})
    entries = doc["images"]
    if not isinstance(entries, list):
        raise MapFormatError(L.IMAGES_JSON, "images must be a JSON list")
    images = []
    for i, obj in enumerate(entries):
        name, camera, T, ts = codec.image_entry_from_json(obj, i)
        rel = f"{L.IMAGES_DIR}/{name}"
        if rel not in files:
            raise MapFormatError(L.MANIFEST, f"does not list {rel} (image {i} of images.json)")
        data = b""
        if load_images:
            data = (root / rel).read_bytes()
            check_image_data(data, camera, rel)
        images.append(DatabaseImage(name, camera, T, data, ts))
    problem = L.collision_problem([im.name for im in images])
    if problem:
        raise MapFormatError(L.IMAGES_JSON, f"image names: {problem}")
    listed = {f"{L.IMAGES_DIR}/{im.name}" for im in images}
    for rel in files:
        if rel.startswith(L.IMAGES_DIR + "/") and rel not in listed:
            raise MapFormatError(L.MANIFEST, f"lists {rel}, which no entry of images.json uses")
    return images


# ----------------------------------------------------------------------------- verify


def verify_map(path: str | os.PathLike) -> list[str]:
    """Every problem found in a map folder, as ``"<file>: <problem>"`` strings ([] = valid).

    Checks all files against the manifest (all mismatches are reported, not just the first),
    reports files the manifest does not list, then reads and validates the content.
    """
    root = Path(path)
    try:
        files = _read_manifest(root)
    except MapFormatError as exc:
        return [str(exc)]
    problems = [str(e) for rel in sorted(files) if (e := _file_problem(root, rel, files[rel], True))]
    problems += [f"{rel}: not listed in manifest.json" for rel in _unlisted_files(root, files)]
    if problems:
        return problems
    try:
        _read_content(root, files, load_images=True)
    except MapFormatError as exc:
        problems.append(str(exc))
    return problems
