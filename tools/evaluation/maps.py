"""Build (or reuse) the maps a Table I run needs, from a synthetic world, a 7-Scenes folder or
a TUM RGB-D sequence with the tum-fr1-rpy protocol files.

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

import hashlib

import numpy as np

from .queries import (
    QuerySet, read_7scenes_queries, read_pose_file_queries, read_robot_run, seven_scenes_frames,
    seven_scenes_split,
)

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


#: TUM's published calibration of the freiburg1 colour camera (distorted raw images), COLMAP order.
TUM_FR1_CAMERA = ("FULL_OPENCV:517.306408,516.469215,318.643040,255.313989,"
                  "0.262383,-0.953104,-0.005358,0.002628,1.163314,0,0,0")
TUM_PROTOCOL_FILES = ("map_frames.txt", "db_frames.txt", "queries_gt.txt")


def tum_maps_dir(maps_dir: str | Path, camera_spec: str) -> Path:
    """Where ``tum_maps`` keeps its maps for one colour camera (maps differ by camera)."""
    model = camera_spec.split(":", 1)[0].lower()
    return Path(maps_dir) / f"tum-{model}-{hashlib.sha1(camera_spec.encode()).hexdigest()[:8]}"


def _times(path: Path) -> np.ndarray:
    try:
        return np.atleast_1d(np.loadtxt(path, dtype=np.float64, comments="#", usecols=0))
    except ValueError as exc:
        raise ValueError(f"{path}: expected one timestamp per line ({exc})") from None


def frames_at(rec, path: Path) -> list[int]:
    """Indices of the recording's frames at the timestamps of ``path`` (one a line)."""
    stamps = np.array([f.timestamp for f in rec.frames])
    want = _times(path)
    idx = [int(np.argmin(np.abs(stamps - t))) for t in want]
    off = [float(abs(stamps[i] - t)) for i, t in zip(idx, want)]
    if max(off) > 1e-4:
        k = int(np.argmax(off))
        raise ValueError(f"{path}: timestamp {want[k]:.6f} is not a frame of the (selected) "
                         "recording (no depth within 20 ms, no pose, or not a map frame)")
    return idx


def tum_maps(folder: str | Path, maps_dir: str | Path, kinds=("lidar",),
             camera_spec: str = TUM_FR1_CAMERA, build_options: dict | None = None,
             rebuild: bool = False) -> tuple[dict, QuerySet]:
    """-> ({"lidar": MapData, ...}, the queries of ``queries_gt.txt``) for a TUM RGB-D folder
    holding the protocol files (see the module doc)."""
    from cloudvision_vps.mapstore.readers import read_recording
    from cloudvision_vps.mapstore.readers.common import image_size, parse_camera_spec

    root = Path(folder)
    for name in TUM_PROTOCOL_FILES:
        if not (root / name).is_file():
            raise FileNotFoundError(f"{root / name}: not found (the TUM protocol needs "
                                    f"{', '.join(TUM_PROTOCOL_FILES)})")
    probe = read_recording(root, "tum-rgbd")
    w, h = image_size(probe.frames[0].image_path)
    camera = parse_camera_spec(camera_spec, w, h, "camera")
    rec = read_recording(root, "tum-rgbd", camera=camera)
    idx = frames_at(rec, root / "map_frames.txt")
    rec = rec.subset(idx)
    db = frames_at(rec, root / "db_frames.txt")
    out = tum_maps_dir(maps_dir, camera_spec)
    out.mkdir(parents=True, exist_ok=True)
    (out / "db_list.txt").write_text("".join(f"{rec.frames[i].name}\n" for i in db))
    opts = {"db_list": str(out / "db_list.txt"), **(build_options or {})}
    maps = {k: _build(rec, k, out / k, opts, rebuild) for k in kinds}
    queries = read_pose_file_queries(root, root / "queries_gt.txt", camera, fmt="tum")
    db_names = {Path(im.name).stem for im in maps[kinds[0]].images}
    clash = [q.name for q in queries.queries if Path(q.name).stem in db_names]
    if clash:
        raise ValueError(f"{root / 'queries_gt.txt'}: {clash[:3]} are database images of the map")
    queries.metadata.update(camera=camera_spec, map_frames=len(idx),
                            database_images=maps[kinds[0]].num_images)
    return maps, queries
