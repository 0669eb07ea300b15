"""Map format v1: a folder (or a single-file ZIP archive of it) holding the map points, the
database images with their cameras and poses, the co-visibility index, metadata and a manifest
of SHA-256 checksums. Specification: docs/map-format.md.

    write_map(map_data, folder)            atomic (temporary folder + rename)
    read_map(folder) -> MapData            validates everything, raises MapFormatError
    pack_map(folder, archive) / unpack_map(archive, folder)   hostile-archive safe
"""
from .archive import pack_map, unpack_map
from .errors import MapFormatError
from .layout import FORMAT_NAME, FORMAT_VERSION
from .model import DatabaseImage, MapData, covis_from_rows
from .reader import MapInfo, read_map, read_map_metadata, verify_map
from .writer import write_map

__all__ = [
    "DatabaseImage", "MapData", "MapFormatError", "MapInfo", "FORMAT_NAME", "FORMAT_VERSION",
    "covis_from_rows", "pack_map", "read_map", "read_map_metadata", "unpack_map", "verify_map",
    "write_map",
]
