"""Synthetic scout/robot world: a textured indoor site rendered by CPU ray casting.

``generate_world(scenario, out, seed=0, **options)`` writes::

    OUT/world.json        scenario, seed, options, counts, generator version, frame conventions
    OUT/scene/            mesh.ply (ground-truth geometry) + atlas.png, tri_uv.npy,
                          tri_material.npy, tri_object.npy, scene.json (to re-render)
    OUT/scene_robot/      office-changed only: the site as the robot saw it (moved objects,
                          other lights)
    OUT/scout/            KITTI odometry layout: image_2/NNNNNN.png, velodyne/NNNNNN.bin
                          (float32 x, y, z, intensity, LiDAR frame), calib.txt (P0..P3 = K[I|0],
                          Tr = T_cam_lidar), poses.txt (3x4 T_world_cam per line), times.txt;
                          *-moving scenarios: labels/NNNNNN.label (SemanticKITTI uint32 per
                          velodyne point: 0 static, 254/258 on a moving person/cart; the
                          movers and their poses per frame are in world.json scout.movers)
    OUT/scout_rgbd/       (rgbd=True) 7-Scenes layout: frame-NNNNNN.color.png / .depth.png
                          (uint16 mm, 0 invalid) / .pose.txt (4x4 T_world_cam), camera-intrinsics.txt
    OUT/robot/            images/NNNNNN.png, camera.json (Camera.to_dict()), poses.txt
                          (``name tx ty tz qx qy qz qw`` = T_map_cam), times.txt (``name seconds``)

Conventions: the world frame IS the map frame (metres, right-handed, z up, floor at z = 0).
KITTI poses are camera-to-world in that frame, so frame 0 is NOT the identity: readers must not
assume it is. Camera frame = OpenCV optical (x right, y down, z forward); pixel centres at
integer coordinates. LiDAR frame: x forward, y left, z up.

Moving objects (``office-moving``, ``small-moving``, ``movers.py``) are not in ``scene/``: it
holds the static site only, the ground truth a map should converge to.

``load_scene(world_dir)`` -> ``Scene`` with ``render(camera, T_world_cam) -> (rgb (H, W, 3)
uint8, depth (H, W) float32 metres, 0 where no hit)`` and ``render_depth(camera, T_world_cam)``.

Importing this package is light; open3d, cv2 and skimage load when a world is built/rendered.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from .scene import Scene

SCENARIO_NAMES = ("office", "small", "office-changed", "office-moving", "small-moving")

__all__ = ["SCENARIO_NAMES", "generate_world", "load_scene"]


def generate_world(scenario: str, out: Path, seed: int = 0, **options) -> Path:
    """Generate a world (see the module docstring and ``generate.DEFAULT_OPTIONS``)."""
    from .generate import generate_world as _gen

    return _gen(scenario, out, seed, **options)


def load_scene(world_dir: Path, which: str = "scout") -> "Scene":
    """The saved scene of a world folder: ``which="scout"`` (the map site, ``scene/``) or
    ``"robot"`` (the site the robot saw: ``scene_robot/`` for office-changed, else ``scene/``)."""
    from .scene import Scene

    world_dir = Path(world_dir)
    if which not in ("scout", "robot"):
        raise ValueError(f"which must be 'scout' or 'robot', got {which!r}")
    folder = world_dir / "scene"
    if which == "robot" and (world_dir / "scene_robot").is_dir():
        folder = world_dir / "scene_robot"
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no scene folder (is {world_dir} a generated world?)")
    return Scene.load(folder)
