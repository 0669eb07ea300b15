"""Build (or reuse) the maps a Table I run needs, from a synthetic world or a 7-Scenes folder.

- world folder: the LiDAR map and the raw-scan map from ``DIR/scout`` (KITTI layout), queries
  from ``DIR/robot``;
- 7-Scenes folder: database images = every ``step``-th frame, queries = the other frames;
  the map points come from the depth of ALL frames (``map_depth="all"``, the protocol of the
  issue: the scout's depth covers the whole sequence) or of the database frames only
  (``map_depth="database"``: the query frames' depth never enters a map).

Built maps are written to ``maps_dir/{lidar,raw}`` and read back from there on the next run
(hloc's "skip work already on disk"); ``rebuild=True`` rebuilds them.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

from .queries import QuerySet, read_7scenes_queries, read_robot_run, seven_scenes_frames, seven_scenes_split

log = logging.getLogger(__name__)


def _build(recording, kind: str, out: Path, build_options: dict, rebuild: bool):
    from cloudvision_vps.mapstore.build import BuildOptions, build_map
    from cloudvision_vps.mapstore.format import read_map, write_map

    if out.is_dir() and not rebuild:
        log.info("reusing the %s map at %s", kind, out)
        return read_map(out)
    opts = BuildOptions(**{**build_options, "raw": kind == "raw"})
    t0 = time.perf_counter()
    m = build_map(recording, opts)
    m.metadata.setdefault("eval", {})["built_s"] = time.perf_counter() - t0
    write_map(m, out)
    log.info("built the %s map: %d points, %d images in %.1f s -> %s", kind, m.num_points,
             m.num_images, time.perf_counter() - t0, out)
    return m


def world_maps(world: str | Path, maps_dir: str | Path, kinds=("lidar", "raw"),
               build_options: dict | None = None, rebuild: bool = False) -> tuple[dict, QuerySet]:
    """-> ({"lidar": MapData, "raw": MapData}, robot queries) for a world folder."""
    from cloudvision_vps.mapstore.readers import read_recording

    world = Path(world)
    scout = world / "scout"
    if not scout.is_dir():
        raise FileNotFoundError(f"{scout}: not found (a world folder holds scout/ and robot/)")
    queries = read_robot_run(world / "robot")
    rec = read_recording(scout, "kitti")
    maps = {k: _build(rec, k, Path(maps_dir) / k, build_options or {}, rebuild) for k in kinds}
    return maps, queries


MAP_DEPTH = ("all", "database")


def seven_scenes_maps_dir(maps_dir: str | Path, map_depth: str = "all") -> Path:
    """Where ``seven_scenes_maps`` keeps its maps (``<that>/lidar``, ``<that>/raw``)."""
    return Path(maps_dir) / f"depth-{map_depth}"


def seven_scenes_maps(folder: str | Path, maps_dir: str | Path, kinds=("lidar", "raw"),
                      step: int = 10, build_options: dict | None = None,
                      rebuild: bool = False, map_depth: str = "all") -> tuple[dict, QuerySet]:
    """-> ({"lidar": MapData, "raw": MapData}, the query split) for a 7-Scenes folder."""
    from cloudvision_vps.mapstore.readers import read_recording

    if map_depth not in MAP_DEPTH:
        raise ValueError(f"map_depth must be one of {MAP_DEPTH}, got {map_depth!r}")
    numbers = [n for n, _ in seven_scenes_frames(folder)]
    db_numbers, _ = seven_scenes_split(numbers, step)
    rec = read_recording(folder, "7scenes")
    db_set = set(db_numbers)
    db_idx = [i for i, f in enumerate(rec.frames) if _frame_number(f.name) in db_set]
    if len(db_idx) != len(db_numbers):
        raise ValueError(f"{folder}: the recording has {len(db_idx)} of the {len(db_numbers)} database frames")
    if map_depth == "database":
        rec = rec.subset(db_idx)
        opts = {"every": 1, **(build_options or {})}
    else:  # all frames' depth, database images = the same every step-th frames
        if db_idx != list(range(0, len(rec.frames), step)):
            raise ValueError(f"{folder}: database frames are not every {step}-th frame of the recording")
        opts = {"every": step, **(build_options or {})}
    maps_dir = seven_scenes_maps_dir(maps_dir, map_depth)
    maps = {k: _build(rec, k, maps_dir / k, opts, rebuild) for k in kinds}
    queries = read_7scenes_queries(folder, step, exclude_names={im.name for im in maps[kinds[0]].images})
    return maps, queries


def _frame_number(name: str) -> int:
    stem = Path(name).name.split(".")[0]  # frame-000150
    return int(stem.split("-")[-1])
