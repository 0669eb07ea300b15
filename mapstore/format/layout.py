"""File names, constants and path rules of map format v1 (see docs/map-format.md)."""
from __future__ import annotations

import re

FORMAT_NAME = "cloudvision-map"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)

MANIFEST = "manifest.json"
METADATA = "metadata.json"
POINTS = "points.npy"
COLORS = "colors.npy"
INTENSITY = "intensity.npy"
IMAGES_JSON = "images.json"
IMAGES_DIR = "images"
COVIS_INDPTR = "covis_indptr.npy"
COVIS_INDICES = "covis_indices.npy"

REQUIRED_FILES = (METADATA, POINTS, IMAGES_JSON, COVIS_INDPTR, COVIS_INDICES)
OPTIONAL_FILES = (COLORS, INTENSITY)

UNITS = "metre"
# Written to metadata.json and required verbatim by the reader: a map in other conventions
# must be converted by its producer, never reinterpreted by a consumer.
CONVENTIONS = {
    "pose": "T_map_cam maps camera-frame points into the map frame",
    "camera_frame": "opencv_optical",  # x right, y down, z forward
    "pixel_center": "top_left_pixel_at_0_0",  # OpenCV; COLMAP is (0.5, 0.5)
    "quaternion": "xyzw",
    "map_frame": "right_handed_z_up_if_gravity_known",
}

QUAT_NORM_TOL = 1e-6  # |‖q‖ - 1| allowed in images.json
ROTATION_ATOL = 1e-5  # max |R Rᵀ - I| allowed for an in-memory T_map_cam
MAX_JSON_BYTES = 256 * 2**20  # refuse to parse larger JSON files
MAX_PATH_LENGTH = 255
MAX_COMPONENT_LENGTH = 128

_COMPONENT = re.compile(r"[A-Za-z0-9_+=@,-][A-Za-z0-9._+=@,-]*")


def path_problem(rel: str) -> str | None:
    """Why ``rel`` is not a safe relative file path inside a map, or None if it is.

    Safe: '/'-separated components of ``[A-Za-z0-9._+=@,-]``, none empty, none starting with
    '.', no backslash, not absolute, at most 255 characters in all and 128 per component.
    """
    if not isinstance(rel, str):
        return f"path must be a string, got {type(rel).__name__}"
    if not rel:
        return "path is empty"
    if len(rel) > MAX_PATH_LENGTH:
        return f"path is longer than {MAX_PATH_LENGTH} characters"
    if "\\" in rel:
        return f"path {rel!r} contains a backslash"
    if rel.startswith("/"):
        return f"path {rel!r} is absolute"
    for part in rel.split("/"):
        if part in ("", ".", ".."):
            return f"path {rel!r} has an empty, '.' or '..' component"
        if len(part) > MAX_COMPONENT_LENGTH:
            return f"path {rel!r} has a component longer than {MAX_COMPONENT_LENGTH} characters"
        if not _COMPONENT.fullmatch(part):
            return (
                f"path {rel!r} has component {part!r}: use only letters, digits and ._+=@,- "
                "and do not start with '.'"
            )
    return None


def collision_problem(paths: list[str]) -> str | None:
    """Why a set of relative paths cannot coexist in one folder on every file system
    (exact or case-insensitive duplicates, a file that is also a folder), or None."""
    seen: dict[str, str] = {}
    for p in paths:
        key = p.casefold()
        if key in seen:
            if seen[key] == p:
                return f"duplicate path {p!r}"
            return f"paths {seen[key]!r} and {p!r} differ only in case"
        seen[key] = p
    for p in paths:
        parts = p.casefold().split("/")
        for i in range(1, len(parts)):
            prefix = "/".join(parts[:i])
            if prefix in seen:
                return f"{seen[prefix]!r} is a file but {p!r} needs it to be a folder"
    return None
