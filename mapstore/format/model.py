"""In-memory map: ``DatabaseImage``, ``MapData`` and its validation (the same rules the reader
applies to files; every error names the file the data lives in on disk)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from . import layout as L
from .errors import MapFormatError
from .imagefile import image_size


@dataclass
class DatabaseImage:
    """One database image: its encoded file, camera model and camera-to-map pose."""

    name: str  # unique within the map and a safe relative path, e.g. "000123.png"
    camera: Camera
    T_map_cam: Pose  # camera-to-map: its translation is the camera centre in the map frame
    data: bytes  # the encoded image file (PNG or JPEG), as recorded
    timestamp: float | None = None  # seconds, as recorded

    @property
    def file(self) -> str:
        """Path of the image file in the map folder, relative to ``images/``."""
        return self.name


@dataclass
class MapData:
    """A map in memory. Arrays are exactly these dtypes and shapes (``validate`` checks)."""

    points: np.ndarray  # (N, 3) float32, map frame, metres
    images: list[DatabaseImage]
    covis_indptr: np.ndarray  # (M + 1,) int64, CSR over the M images
    covis_indices: np.ndarray  # (nnz,) int32 point ids; row i = indices[indptr[i]:indptr[i+1]]
    colors: np.ndarray | None = None  # (N, 3) uint8 RGB
    intensity: np.ndarray | None = None  # (N,) float32
    metadata: dict = field(default_factory=dict)  # JSON-able: "source", "build", ...

    # ----------------------------------------------------------------- helpers
    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def num_images(self) -> int:
        return len(self.images)

    def covisible(self, i: int) -> np.ndarray:
        """(K,) int32 ids of the points seen by image ``i`` (sorted, a read-only view)."""
        if not 0 <= i < self.num_images:
            raise IndexError(f"image index {i} out of range [0, {self.num_images})")
        row = self.covis_indices[int(self.covis_indptr[i]) : int(self.covis_indptr[i + 1])]
        row = row.view()
        row.setflags(write=False)
        return row

    def image_index(self, name: str) -> int:
        """Index of the image called ``name``; KeyError if there is none."""
        for i, im in enumerate(self.images):
            if im.name == name:
                return i
        raise KeyError(f"no image named {name!r} in the map")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners, each (3,) float64, of the points; ValueError if there are none."""
        if self.num_points == 0:
            raise ValueError("the map has no points: bounds are undefined")
        p = np.asarray(self.points)
        return p.min(axis=0).astype(np.float64), p.max(axis=0).astype(np.float64)

    # ----------------------------------------------------------------- validation
    def validate(self, check_images: bool = True) -> None:
        """Raise MapFormatError (naming the file) unless this map can be written as-is.

        ``check_images=False`` skips the checks on ``DatabaseImage.data`` (a map read with
        ``load_images=False`` has empty data).
        """
        n = _check_array(self.points, L.POINTS, np.float32, (None, 3))
        _check_finite(self.points, L.POINTS)
        if self.colors is not None:
            _check_array(self.colors, L.COLORS, np.uint8, (n, 3))
        if self.intensity is not None:
            _check_array(self.intensity, L.INTENSITY, np.float32, (n,))
            _check_finite(self.intensity, L.INTENSITY)
        if not isinstance(self.images, (list, tuple)):
            raise MapFormatError(L.IMAGES_JSON, f"images must be a list, got {type(self.images).__name__}")
        for i, im in enumerate(self.images):
            validate_image(im, i, check_data=check_images)
        names = [im.name for im in self.images]
        problem = L.collision_problem(names)
        if problem:
            raise MapFormatError(L.IMAGES_JSON, f"image names: {problem}")
        validate_covis(self.covis_indptr, self.covis_indices, len(self.images), n)
        validate_metadata(self.metadata)


def _check_array(a, file: str, dtype, shape: Sequence[int | None]) -> int:
    """Check type, dtype and shape (None = any); return the first dimension."""
    if not isinstance(a, np.ndarray):
        raise MapFormatError(file, f"must be a numpy array, got {type(a).__name__}")
    if a.dtype != np.dtype(dtype):
        raise MapFormatError(
            file, f"dtype is {a.dtype}, expected {np.dtype(dtype)} (convert with .astype)"
        )
    want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise MapFormatError(file, f"shape is {a.shape}, expected {want}")
    return int(a.shape[0])


def _check_finite(a: np.ndarray, file: str) -> None:
    if a.size and not np.isfinite(a).all():
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise MapFormatError(file, f"{bad} non-finite values (NaN or inf)")


def validate_image(im: DatabaseImage, i: int, check_data: bool = True) -> None:
    """Check one database image (index ``i`` in the map) in memory."""
    where = L.IMAGES_JSON
    if not isinstance(im, DatabaseImage):
        raise MapFormatError(where, f"image {i} is a {type(im).__name__}, not a DatabaseImage")
    problem = L.path_problem(im.name)
    if problem:
        raise MapFormatError(where, f"image {i} name is unsafe: {problem}")
    label = f"image {i} ({im.name!r})"
    if not isinstance(im.camera, Camera):
        raise MapFormatError(where, f"{label}: camera is a {type(im.camera).__name__}, not a Camera")
    if not isinstance(im.T_map_cam, Pose):
        raise MapFormatError(where, f"{label}: T_map_cam is a {type(im.T_map_cam).__name__}, not a Pose")
    try:
        Pose.from_matrix(im.T_map_cam.matrix(), check=True, atol=L.ROTATION_ATOL)
    except ValueError as exc:
        raise MapFormatError(where, f"{label}: T_map_cam is not rigid: {exc}") from None
    ts = im.timestamp
    if ts is not None and (
        isinstance(ts, bool) or not isinstance(ts, (int, float)) or not math.isfinite(ts)
    ):
        raise MapFormatError(where, f"{label}: timestamp must be a finite number or None, got {ts!r}")
    if check_data:
        check_image_data(im.data, im.camera, f"{L.IMAGES_DIR}/{im.file}")


def check_image_data(data: bytes, camera: Camera, file: str) -> None:
    """The encoded image must be a PNG or JPEG of the camera's size."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MapFormatError(file, f"image data must be bytes, got {type(data).__name__}")
    if len(data) == 0:
        raise MapFormatError(file, "image data is empty")
    try:
        w, h = image_size(data if isinstance(data, bytes) else bytes(data))
    except ValueError as exc:
        raise MapFormatError(file, f"unreadable image: {exc}") from None
    if (w, h) != (camera.width, camera.height):
        raise MapFormatError(
            file, f"image is {w}x{h} pixels but its camera is {camera.width}x{camera.height}"
        )


def validate_covis(indptr, indices, num_images: int, num_points: int) -> None:
    """CSR checks: dtypes, shapes, indptr[0] == 0, non-decreasing, indptr[-1] == nnz, point ids
    in [0, num_points), each row strictly increasing (sorted, no duplicates)."""
    _check_array(indptr, L.COVIS_INDPTR, np.int64, (num_images + 1,))
    nnz = _check_array(indices, L.COVIS_INDICES, np.int32, (None,))
    if indptr[0] != 0:
        raise MapFormatError(L.COVIS_INDPTR, f"indptr[0] is {int(indptr[0])}, expected 0")
    steps = np.diff(indptr)
    if np.any(steps < 0):
        i = int(np.argmax(steps < 0))
        raise MapFormatError(
            L.COVIS_INDPTR,
            f"not monotonic: indptr[{i + 1}] = {int(indptr[i + 1])} < indptr[{i}] = {int(indptr[i])}",
        )
    if int(indptr[-1]) != nnz:
        raise MapFormatError(
            L.COVIS_INDPTR, f"indptr[-1] = {int(indptr[-1])} but covis_indices has {nnz} entries"
        )
    if nnz == 0:
        return
    lo, hi = int(indices.min()), int(indices.max())
    if lo < 0 or hi >= num_points:
        j = int(np.argmax((indices < 0) | (indices >= num_points)))
        raise MapFormatError(
            L.COVIS_INDICES,
            f"point index {int(indices[j])} at position {j} is out of range [0, {num_points})",
        )
    d = np.diff(indices.astype(np.int64))
    row_start = np.zeros(nnz, dtype=bool)  # True where a new row begins
    row_start[indptr[1:-1][indptr[1:-1] < nnz]] = True
    bad = (d <= 0) & ~row_start[1:]
    if np.any(bad):
        j = int(np.argmax(bad)) + 1
        row = int(np.searchsorted(indptr, j, side="right") - 1)
        raise MapFormatError(
            L.COVIS_INDICES,
            f"row of image {row} is not strictly increasing at position {j} "
            f"({int(indices[j - 1])} then {int(indices[j])}); sort and deduplicate each row",
        )


def validate_metadata(metadata) -> None:
    if not isinstance(metadata, dict):
        raise MapFormatError(L.METADATA, f"metadata must be a dict, got {type(metadata).__name__}")
    try:
        json.dumps(metadata, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise MapFormatError(L.METADATA, f"metadata is not JSON-serialisable: {exc}") from None
    bad = [k for k in metadata if not isinstance(k, str)]
    if bad:
        raise MapFormatError(L.METADATA, f"metadata keys must be strings, got {bad[:3]!r}")


def covis_from_rows(rows: Sequence[np.ndarray], num_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Build the CSR co-visibility from one array of point ids per image.

    rows: M arrays of integer point ids in [0, num_points) (any order, duplicates allowed).
    Returns (indptr (M + 1,) int64, indices (nnz,) int32) with each row sorted and unique.
    """
    clean = []
    for i, r in enumerate(rows):
        r = np.asarray(r).reshape(-1)
        if r.size and not np.issubdtype(r.dtype, np.integer):
            raise ValueError(f"row {i} must hold integers, got {r.dtype}")
        r = np.unique(r.astype(np.int64))
        if r.size and (r[0] < 0 or r[-1] >= num_points):
            raise ValueError(f"row {i} has point ids outside [0, {num_points})")
        clean.append(r)
    indptr = np.zeros(len(clean) + 1, dtype=np.int64)
    indptr[1:] = np.cumsum([len(r) for r in clean])
    indices = np.concatenate(clean).astype(np.int32) if clean else np.zeros(0, np.int32)
    return indptr, indices
