"""The benchmark's datasets: a map folder, its query images with ground truth, a name.

- ``world``: the synthetic world (``cloudvision world generate --scenario small``), generated
  once into the cache folder and reused (its stamp names the generator version); the map is
  built from ``scout/`` (KITTI layout), the queries are ``robot/``.
- ``7scenes``: the shared redkitchen frames; the map from the database frames 150, 160, ...,
  190 only, the queries are the other 45 frames (``cloudvision_vps.evaluation`` split, colour
  camera 525 / 525 / 320 / 240).
- ``tum``: the shared TUM RGB-D freiburg1_rpy protocol (``cloudvision eval --tum``: map from the
  depth of the first half, 70 database images, 116 queries, TUM's published distorted colour
  calibration): the main real benchmark.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CACHE = Path(os.environ.get("CLOUDVISION_BENCH_CACHE", "/tmp/cv-bench-worlds"))
SHARED_DATA = Path(os.environ.get("CLOUDVISION_SHARED", REPO.parent / "shared")) / "data"
DEFAULT_7SCENES = SHARED_DATA / "7scenes-redkitchen-50"
DEFAULT_TUM = SHARED_DATA / "tum-fr1-rpy"


@dataclass
class Dataset:
    name: str
    map_dir: Path        # map format v1 folder
    queries: list        # cloudvision_vps.evaluation.queries.Query (name, image_path, camera, T_map_cam)
    num_db_images: int

    def subset(self, n: int | None) -> "Dataset":
        """``n`` queries evenly spread over the run (all when None)."""
        if n is None or n >= len(self.queries):
            return self
        import numpy as np

        idx = np.unique(np.linspace(0, len(self.queries) - 1, n).round().astype(int))
        return Dataset(self.name, self.map_dir, [self.queries[i] for i in idx], self.num_db_images)


def world_dataset(cache: Path = DEFAULT_CACHE, preset: str = "small", seed: int = 0) -> Dataset:
    """The synthetic world (generated on first use: ~1 min for "small" on 2 free cores)."""
    from cloudvision_vps.demo import ensure_map, ensure_world, world_params
    from cloudvision_vps.evaluation.queries import read_robot_run
    from cloudvision_vps.mapstore.format import read_map

    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    world = ensure_world(cache / preset, preset, seed)
    map_dir = ensure_map(world / "scout", cache / f"{preset}-map", world_params(preset, seed))
    queries = read_robot_run(world / "robot").queries
    return Dataset(f"world-{preset}", map_dir, queries, read_map(map_dir, verify=False).num_images)


def seven_scenes_dataset(folder: Path = DEFAULT_7SCENES, cache: Path = DEFAULT_CACHE,
                         step: int = 10, build_options: dict | None = None) -> Dataset:
    """The 7-Scenes split of ``folder`` (map built once into the cache folder; maps built with
    other ``build_options`` than the defaults are kept apart)."""
    from cloudvision_vps.evaluation.maps import seven_scenes_maps, seven_scenes_maps_dir

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: 7-Scenes frames not found (pass --7scenes DIR or "
                                "--datasets world)")
    maps_dir = Path(cache) / (f"7scenes-{folder.name}-step{step}" + _options_suffix(build_options))
    maps, queries = seven_scenes_maps(folder, maps_dir, kinds=("lidar",), step=step,
                                      build_options=build_options)
    return Dataset("7scenes", seven_scenes_maps_dir(maps_dir) / "lidar", queries.queries,
                   maps["lidar"].num_images)


def _options_suffix(build_options: dict | None) -> str:
    return "".join(f"-{k}-{v}" for k, v in sorted((build_options or {}).items()))


def tum_dataset(folder: Path = DEFAULT_TUM, cache: Path = DEFAULT_CACHE,
                build_options: dict | None = None) -> Dataset:
    """The tum-fr1-rpy protocol of ``folder`` (map built once into the cache folder)."""
    from cloudvision_vps.evaluation.maps import TUM_FR1_CAMERA, tum_maps, tum_maps_dir

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: TUM RGB-D frames not found (pass --tum DIR)")
    maps_dir = Path(cache) / (f"tum-{folder.name}" + _options_suffix(build_options))
    maps, queries = tum_maps(folder, maps_dir, kinds=("lidar",), build_options=build_options)
    return Dataset("tum", tum_maps_dir(maps_dir, TUM_FR1_CAMERA) / "lidar", queries.queries,
                   maps["lidar"].num_images)


def load_datasets(names: list[str], cache: Path, seven_scenes: Path,
                  required: bool = False, tum: Path = DEFAULT_TUM,
                  build_options: dict | None = None) -> tuple[list[Dataset], list[str]]:
    """-> (datasets, reasons for those skipped). The real sets (7-Scenes, TUM) are optional
    unless ``required`` (a checkout without ../shared still runs on the synthetic world);
    ``build_options``: ``BuildOptions`` fields for their maps."""
    out, skipped = [], []
    real = {"7scenes": (seven_scenes, seven_scenes_dataset, "--7scenes"),
            "tum": (tum, tum_dataset, "--tum")}
    for name in names:
        if name == "world":
            out.append(world_dataset(cache))
        elif name == "office":  # the synthetic world: 520 database images, 300 queries
            out.append(world_dataset(cache, "office"))
        elif name in real:
            folder, make, flag = real[name]
            if not Path(folder).is_dir() and not required:
                skipped.append(f"{name}: {folder} not found (pass {flag} DIR)")
                log.warning("%s", skipped[-1])
                continue
            out.append(make(folder, cache, build_options=build_options))
        else:
            raise ValueError(f"unknown dataset {name!r}; valid: world, office, 7scenes, tum")
    if not out:
        raise ValueError(f"no dataset to run: {'; '.join(skipped)}")
    return out, skipped
