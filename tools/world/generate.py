"""``generate_world``: build a scenario, run the scout and the robot through it, write it out.

The recipe: layout -> textured mesh (``Scene``) -> scout run (camera + LiDAR at 10 Hz, KITTI
layout, optional 7-Scenes RGB-D) -> robot run (camera only, own intrinsics, offset trajectory)
-> ``world.json``. Every random choice comes from its own ``numpy`` Generator seeded by
``(seed, stream)``, so the same seed gives byte-identical files.
"""
from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from . import layout as layouts
from . import movers as mv
from .mesh import build_mesh
from .scene import Scene
from .sensors import CameraEffects, LidarSpec, camera_mount, develop_image, lidar_mount, lidar_scan
from .textures import build_atlas
from .trajectory import LoopPath, arc_positions, base_poses, clear_lateral, rot_zyx, smooth_signal
from .writers import KittiWriter, RobotWriter, SevenScenesWriter

log = logging.getLogger(__name__)
GENERATOR_VERSION = "1.3"
# random streams (the second element of every Generator seed)
RNG_LAYOUT, RNG_ATLAS, RNG_MESH, RNG_SCOUT, RNG_ROBOT, RNG_SCOUT_NOISE, RNG_ROBOT_NOISE, RNG_CHANGE, \
    RNG_MOVERS = range(1, 10)


@dataclass(frozen=True)
class ScenarioSpec:
    build: Callable[[np.random.Generator], layouts.Layout]
    scout_frames: int
    robot_frames: int
    changed: bool          # robot run in a changed site (moved objects, other lighting/exposure)
    description: str
    movers: bool = False   # objects move during both runs (movers.scenario_movers)


SCENARIOS: dict[str, ScenarioSpec] = {
    "office": ScenarioSpec(layouts.office_layout, 520, 300, False,
                           "six rooms around a corridor ring (77 m loop), doors, furniture"),
    "small": ScenarioSpec(layouts.small_layout, 72, 24, False, "one furnished room (fast tests)"),
    "office-changed": ScenarioSpec(layouts.office_layout, 520, 300, True,
                                   "office; the robot runs under other lighting/exposure with objects moved"),
    "office-moving": ScenarioSpec(layouts.office_layout, 520, 300, False,
                                  "office with carts and people moving during the scout run (some with "
                                  "the scout, some crossing or coming the other way) and others during "
                                  "the robot run; scout/labels/ marks the LiDAR returns on them", True),
    "small-moving": ScenarioSpec(layouts.small_layout, 72, 24, False,
                                 "small with a cart and people moving during both runs (fast tests)", True),
}

DEFAULT_OPTIONS: dict[str, Any] = {
    "scout_frames": None,          # None: the scenario's default
    "robot_frames": None,
    "lateral_offset": 1.0,         # m: robot offsets vary smoothly in [0.3, 1.0] x this
    "heading_offset_deg": 0.0,     # robot heading differs from the scout's by up to +-this
    "handheld": False,             # robot camera carried by hand, looking around
    "rgbd": False,                 # also write the scout run in the 7-Scenes layout
    "image_scale": 1.0,            # scales both cameras (0.25 -> 160 x 120 for tests)
    "noise": True,                 # camera noise + LiDAR range noise / dropouts
    "blur_px": 0.0,                # Gaussian blur sigma of the robot camera, px
    "robot_exposure": None,        # None: 1.0 (office-changed: 0.65)
    "lidar_range_noise": 0.01,     # m (when noise is on)
    "lidar_dropout": 0.01,         # fraction of returns lost (when noise is on)
    "lidar_max_range": 100.0,      # m
    "shadows": True,
    "robot_distortion": False,     # robot camera OPENCV with radial/tangential distortion
    "motion_blur": False,          # robot images smeared by the yaw rate over a 10 ms exposure
    "overwrite": False,
}

SCOUT_K = (525.0, 525.0, 319.5, 239.5)          # at 640 x 480
ROBOT_K = (470.0, 468.0, 322.8, 236.1)
ROBOT_DISTORTION = (-0.12, 0.035, 4e-4, -3e-4)  # OPENCV k1, k2, p1, p2 (robot_distortion=True)
MOTION_BLUR_EXPOSURE_S = 0.01                   # exposure time that smears a turning camera
T_BASE_LIDAR = lidar_mount((0.05, 0.0, 0.92), yaw_deg=1.2, pitch_deg=0.6, roll_deg=-0.4)
T_BASE_SCOUT_CAM = camera_mount((0.22, -0.03, 0.78), yaw_deg=-0.8, pitch_down_deg=4.0, roll_deg=0.3)
T_BASE_ROBOT_CAM = camera_mount((0.15, 0.0, 0.55), yaw_deg=0.5, pitch_down_deg=2.0, roll_deg=-0.5)
SCOUT_RATE_HZ, SCOUT_MAX_SPEED = 10.0, 1.5     # camera + LiDAR at 10 Hz, m/s
ROBOT_RATE_HZ, ROBOT_MAX_SPEED = 5.0, 1.3      # query images at 5 Hz
HANDHELD_HEIGHT = 1.35
LIGHT_SCALE = 1.6      # global light level (radiance ~0.5 on a lit wall 2 m from a lamp)
CLEARANCE = 0.45       # m, closest approach of the robot camera to any surface


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream])


def _check_options(options: dict) -> dict:
    unknown = set(options) - set(DEFAULT_OPTIONS)
    if unknown:
        raise ValueError(f"unknown world option(s) {sorted(unknown)}; valid: {sorted(DEFAULT_OPTIONS)}")
    o = {**DEFAULT_OPTIONS, **options}
    for k in ("scout_frames", "robot_frames"):
        if o[k] is not None and (int(o[k]) != o[k] or o[k] < 2):
            raise ValueError(f"{k} must be an integer >= 2, got {o[k]!r}")
    if not 0.05 <= float(o["image_scale"]) <= 2.0:
        raise ValueError(f"image_scale must be in [0.05, 2], got {o['image_scale']}")
    if float(o["lateral_offset"]) < 0:
        raise ValueError(f"lateral_offset must be >= 0, got {o['lateral_offset']}")
    if not 0 <= float(o["heading_offset_deg"]) <= 180:
        raise ValueError(f"heading_offset_deg must be in [0, 180], got {o['heading_offset_deg']}")
    if not 0 <= float(o["lidar_dropout"]) < 1:
        raise ValueError(f"lidar_dropout must be in [0, 1), got {o['lidar_dropout']}")
    return o


def _prepare_out(out: Path, overwrite: bool) -> None:
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out}: exists and is not empty (pass overwrite=True / --overwrite)")
        if not (out / "world.json").is_file():
            raise FileExistsError(f"{out}: not a world folder (no world.json); refusing to overwrite it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


def build_scene(lay: layouts.Layout, seed: int, atlas=None, light_gain=None, light_tint=None,
                ambient: float = 0.15) -> Scene:
    """The textured scene of a layout (materials from stream RNG_MESH: the same primitives in
    the same order get the same materials, so a changed layout keeps its look)."""
    if atlas is None:
        atlas = build_atlas(_rng(seed, RNG_ATLAS))
    tiles, info = atlas
    mesh = build_mesh(lay, info, tiles.shape[1], _rng(seed, RNG_MESH))
    pos = np.array([lt.position for lt in lay.lights], float)
    col = np.array([np.asarray(lt.color) * lt.intensity * LIGHT_SCALE for lt in lay.lights], float)
    if light_gain is not None:
        col = col * np.asarray(light_gain, float)[:, None]
    if light_tint is not None:
        col = col * np.asarray(light_tint, float)[None, :]
    return Scene(mesh.vertices, mesh.triangles, mesh.tri_uv, mesh.tri_material, tiles, mesh.mat_tile,
                 mesh.mat_gain, mesh.mat_texels_per_m, pos, col, ambient, mesh.tri_object, mesh.object_names)


def generate_world(scenario: str, out: Path, seed: int = 0, **options) -> Path:
    """Generate the world ``scenario`` into ``out`` (see the package docstring for the layout).
    Options: see ``DEFAULT_OPTIONS``. Raises ValueError for an unknown scenario or option,
    FileExistsError when ``out`` is not empty and ``overwrite`` is not set. Returns ``out``."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; valid: {sorted(SCENARIOS)}")
    spec = SCENARIOS[scenario]
    o = _check_options(options)
    out = Path(out)
    _prepare_out(out, bool(o["overwrite"]))
    t0 = time.perf_counter()
    n_scout = int(o["scout_frames"] or spec.scout_frames)
    n_robot = int(o["robot_frames"] or spec.robot_frames)
    sc = float(o["image_scale"])

    lay = spec.build(_rng(seed, RNG_LAYOUT))
    atlas = build_atlas(_rng(seed, RNG_ATLAS))
    scene = build_scene(lay, seed, atlas)
    scene.bake(shadows=bool(o["shadows"]))
    scene.save(out / "scene")
    robot_scene, moved, lighting = scene, [], {}
    if spec.changed:
        crng = _rng(seed, RNG_CHANGE)
        lay_r, moved = layouts.changed_layout(lay, crng)
        gains = crng.uniform(0.35, 1.3, len(lay.lights))
        gains[crng.random(len(lay.lights)) < 0.2] = 0.0          # some lights off
        tint = np.array([1.0, 0.9, 0.72])                          # warmer light
        robot_scene = build_scene(lay_r, seed, atlas, gains, tint, ambient=0.08)
        robot_scene.bake(shadows=bool(o["shadows"]))
        robot_scene.save(out / "scene_robot")
        lighting = {"light_gain": [round(float(g), 4) for g in gains], "tint": tint.tolist(), "ambient": 0.08}
    log.info("scene: %d triangles, %d lights (%.1f s)", len(scene.triangles), len(scene.light_pos),
             time.perf_counter() - t0)

    path = LoopPath(lay.loop, lay.loop_smoothing)
    scout_cam = Camera.pinhole(640, 480, *SCOUT_K).scaled(sc) if sc != 1 else Camera.pinhole(640, 480, *SCOUT_K)
    robot_cam = (Camera("OPENCV", 640, 480, [*ROBOT_K, *ROBOT_DISTORTION]) if o["robot_distortion"]
                 else Camera.pinhole(640, 480, *ROBOT_K))
    robot_cam = robot_cam.scaled(sc) if sc != 1 else robot_cam
    lidar = LidarSpec(max_range=float(o["lidar_max_range"]),
                      range_noise=float(o["lidar_range_noise"]) if o["noise"] else 0.0,
                      dropout=float(o["lidar_dropout"]) if o["noise"] else 0.0)
    mover_kit = (scenario, atlas) if spec.movers else None
    scout_info = _scout_run(out, scene, path, scout_cam, lidar, n_scout, seed, o, mover_kit)
    log.info("scout: %d frames (%.1f s)", n_scout, time.perf_counter() - t0)
    robot_info = _robot_run(out, robot_scene, scene, path, robot_cam, n_robot, seed, o, spec.changed,
                            mover_kit)
    log.info("robot: %d frames (%.1f s)", n_robot, time.perf_counter() - t0)

    T_cam_lidar = T_BASE_SCOUT_CAM.inverse() @ T_BASE_LIDAR
    world = {
        "generator": "cloudvision_vps.world", "generator_version": GENERATOR_VERSION,
        "scenario": scenario, "description": spec.description, "seed": int(seed),
        "options": {k: v for k, v in o.items() if k != "overwrite"},
        "counts": {"scout_frames": n_scout, "robot_frames": n_robot,
                   "triangles": int(len(scene.triangles)), "lights": int(len(scene.light_pos))},
        "conventions": {
            "world_frame": "world frame == map frame: metres, right-handed, z up, floor at z = 0",
            "camera_frame": "OpenCV optical: x right, y down, z forward",
            "pixel_centers": "OpenCV: the centre of the top-left pixel is (0, 0)",
            "scout_poses": "scout/poses.txt: KITTI 3x4 row-major T_world_cam (camera-to-world) in the "
                           "world frame; frame 0 is NOT the identity",
            "scout_calib": "scout/calib.txt: P0..P3 = K [I | 0]; Tr = T_cam_lidar (3x4, LiDAR -> camera)",
            "lidar_frame": "x forward, y left, z up; velodyne/*.bin float32 (x, y, z, intensity)",
            "robot_poses": "robot/poses.txt: name tx ty tz qx qy qz qw = T_map_cam (camera-to-map)",
            "depth": "scout_rgbd depth PNG uint16 millimetres (z in the camera frame), 0 = invalid",
        },
        "site": {"bounds_xy": list(lay.bounds), "ceiling_height_m": lay.height,
                 "loop_length_m": round(path.length, 4), **lay.notes},
        "scout": scout_info,
        "robot": {**robot_info, "scene": "scene_robot" if spec.changed else "scene",
                  "moved_objects": moved, "lighting_change": lighting},
        "T_cam_lidar": np.round(T_cam_lidar.matrix(), 12).tolist(),
    }
    (out / "world.json").write_text(json.dumps(world, indent=1) + "\n")
    log.info("world %s written to %s in %.1f s", scenario, out, time.perf_counter() - t0)
    return out


def _with_movers(scene: Scene, kit, run: str, path: LoopPath, s: np.ndarray, lateral: np.ndarray,
                 t: np.ndarray, seed: int, side: float = 1.0):
    """-> (MovingScene, movers info for world.json) of the scenario's movers in ``run``."""
    scenario, (tiles, info) = kit
    specs = mv.scenario_movers(scenario, run, path.length)
    if run == "robot":
        specs = mv.robot_safe(specs, side)
    poses = [mv.mover_poses(m, path, s, lateral, t) for m in specs]
    mesh = build_mesh(mv.mover_layout(specs), info, tiles.shape[1], _rng(seed, RNG_MOVERS + (run == "robot")))
    mscene = mv.MovingScene(scene, mesh, [m.name for m in specs], poses)
    described = [{**asdict(m), "label": mv.LABEL_MOVING[m.shape] | ((k + 1) << 16),
                  "poses_xy_yaw": [[round(float(T.t[0]), 4), round(float(T.t[1]), 4),
                                    round(float(np.arctan2(T.R[1, 0], T.R[0, 0])), 5)] for T in P]}
                 for k, (m, P) in enumerate(zip(specs, poses))]
    return mscene, described


def _scout_run(out: Path, scene: Scene, path: LoopPath, cam: Camera, lidar: LidarSpec, n: int,
               seed: int, o: dict, mover_kit=None) -> dict:
    rng = _rng(seed, RNG_SCOUT)
    s, speed = arc_positions(path, n, rng, s0=0.0, turn_slowdown=0.6, speed_noise=0.12,
                             rate_hz=SCOUT_RATE_HZ, max_speed=SCOUT_MAX_SPEED)
    t = np.arange(n) / SCOUT_RATE_HZ
    yaw = np.deg2rad(smooth_signal(rng, t, 1.0, 2.0))
    roll = np.deg2rad(smooth_signal(rng, t, 0.5, 0.8))
    pitch = np.deg2rad(smooth_signal(rng, t, 0.5, 0.8))
    z = smooth_signal(rng, t, 0.005, 0.5)
    bases = base_poses(path, s, np.zeros(n), yaw, roll, pitch, z)
    movers, mover_order = [], None
    if mover_kit is not None:
        scene, movers = _with_movers(scene, mover_kit, "scout", path, s, np.zeros(n), t, seed)
        mover_order = [scene.mover_names.index(m["name"]) for m in movers]
    noise_rng = _rng(seed, RNG_SCOUT_NOISE)
    fx = CameraEffects(noise=0.008 if o["noise"] else 0.0, shot_noise=0.01 if o["noise"] else 0.0)
    kitti = KittiWriter(out / "scout")
    rgbd = SevenScenesWriter(out / "scout_rgbd") if o["rgbd"] else None
    for i, T_world_base in enumerate(bases):
        T_world_cam = T_world_base @ T_BASE_SCOUT_CAM
        labels = None
        if movers:
            scene.set_time(i)
        rad, depth = scene.render_linear(cam, T_world_cam)
        rgb = develop_image(rad, fx, noise_rng)
        scan, tri = lidar_scan(scene, T_world_base @ T_BASE_LIDAR, lidar, noise_rng, return_tri=True)
        if movers:
            labels = _labels(scene.mover_of(tri), mover_order, movers)
        kitti.add(rgb, scan, T_world_cam, float(t[i]), labels)
        if rgbd is not None:
            rgbd.add(rgb, depth, T_world_cam)
    kitti.finish(cam, T_BASE_SCOUT_CAM.inverse() @ T_BASE_LIDAR)
    if rgbd is not None:
        rgbd.finish(cam)
    return {"camera": cam.to_dict(), "rate_hz": SCOUT_RATE_HZ, "mean_speed_mps": round(speed, 4),
            "loop_fraction": round(min(1.0, float(s[-1] - s[0] + speed / SCOUT_RATE_HZ) / path.length), 4),
            "T_base_cam": np.round(T_BASE_SCOUT_CAM.matrix(), 12).tolist(),
            "T_base_lidar": np.round(T_BASE_LIDAR.matrix(), 12).tolist(),
            "lidar": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(lidar).items()},
            "camera_effects": asdict(fx), "movers": movers,
            **({"labels": "scout/labels/NNNNNN.label: uint32 per velodyne point (SemanticKITTI); "
                          "low 16 bits 0 = static, 254 moving person, 258 moving cart; high 16 bits "
                          "= 1 + index in scout.movers"} if movers else {})}


def _labels(mover: np.ndarray, order: list[int], movers: list[dict]) -> np.ndarray:
    """Per-return SemanticKITTI labels from the mover index of each hit (-1: static)."""
    lut = np.zeros(len(order) + 1, np.uint32)
    for k, m in enumerate(movers):
        lut[order[k] + 1] = m["label"]
    return lut[mover + 1]


def _robot_run(out: Path, scene: Scene, map_scene: Scene, path: LoopPath, cam: Camera, n: int,
               seed: int, o: dict, changed: bool, mover_kit=None) -> dict:
    rng = _rng(seed, RNG_ROBOT)
    s0 = float(rng.uniform(0, path.length))
    s, speed = arc_positions(path, n, rng, s0=s0, turn_slowdown=0.3, speed_noise=0.25,
                             rate_hz=ROBOT_RATE_HZ, max_speed=ROBOT_MAX_SPEED)
    t = np.arange(n) / ROBOT_RATE_HZ
    hi = float(o["lateral_offset"])
    side = float(rng.choice([-1.0, 1.0]))
    frac = 0.5 + 0.5 * np.tanh(smooth_signal(rng, t, 1.2, 6.0))
    height = HANDHELD_HEIGHT if o["handheld"] else float(T_BASE_ROBOT_CAM.t[2])
    lateral = clear_lateral(path, s, side * (0.3 * hi + 0.7 * hi * frac), height,
                            map_scene.distance if scene is map_scene else _min_distance(scene, map_scene),
                            CLEARANCE)
    D = np.deg2rad(float(o["heading_offset_deg"]))
    head_off = D * np.tanh(1.5 * smooth_signal(rng, t, 1.0, 8.0)) + np.deg2rad(smooth_signal(rng, t, 3.0, 2.0))
    if o["handheld"]:
        xy, head, _ = path.at(s)
        left = np.stack([-np.sin(head), np.cos(head)], -1)
        xy = xy + left * lateral[:, None]
        yaw = head + head_off + np.deg2rad(35.0) * np.tanh(smooth_signal(rng, t, 1.2, 2.0))
        pitch = np.deg2rad(5.0 + smooth_signal(rng, t, 12.0, 1.5))
        roll = np.deg2rad(smooth_signal(rng, t, 4.0, 2.0))
        zc = HANDHELD_HEIGHT + 0.025 * np.sin(2 * np.pi * 1.8 * t) + smooth_signal(rng, t, 0.05, 4.0)
        from .sensors import R_BASE_OPTICAL

        poses = [Pose(rot_zyx(a, b, c) @ R_BASE_OPTICAL, np.array([x, y, zz]))
                 for (x, y), a, b, c, zz in zip(xy, yaw, pitch, roll, zc)]
    else:
        roll = np.deg2rad(smooth_signal(rng, t, 1.0, 0.8))
        pitch = np.deg2rad(smooth_signal(rng, t, 1.0, 0.8))
        z = smooth_signal(rng, t, 0.01, 0.5)
        poses = [T @ T_BASE_ROBOT_CAM for T in base_poses(path, s, lateral, head_off, roll, pitch, z)]
    movers = []
    if mover_kit is not None:
        scene, movers = _with_movers(scene, mover_kit, "robot", path, s, lateral, t, seed, side)
    exposure = o["robot_exposure"]
    if exposure is None:
        exposure = 0.65 if changed else 1.0
    noise_rng = _rng(seed, RNG_ROBOT_NOISE)
    fx = CameraEffects(exposure=float(exposure), noise=0.012 if o["noise"] else 0.0,
                       shot_noise=0.015 if o["noise"] else 0.0, blur_sigma=float(o["blur_px"]),
                       vignetting=0.25)
    writer = RobotWriter(out / "robot")
    t_start = 1000.0
    blur = np.zeros(n)
    if o["motion_blur"]:                      # horizontal smear from the camera's yaw rate
        yaw = np.unwrap([_axis_yaw(T.R) for T in poses])
        blur = np.abs(np.gradient(yaw)) * ROBOT_RATE_HZ * MOTION_BLUR_EXPOSURE_S * cam.fx
    for i, T_map_cam in enumerate(poses):
        if movers:
            scene.set_time(i)
        rad, _ = scene.render_linear(cam, T_map_cam)
        fx_i = replace(fx, motion_blur_px=float(blur[i])) if blur[i] >= 1.0 else fx
        writer.add(develop_image(rad, fx_i, noise_rng), T_map_cam, t_start + float(t[i]))
    writer.finish(cam)
    lat = np.abs(lateral)
    return {"camera": cam.to_dict(), "rate_hz": ROBOT_RATE_HZ, "mean_speed_mps": round(speed, 4),
            "handheld": bool(o["handheld"]), "start_arc_m": round(s0, 4),
            "lateral_offset_m": {"min": round(float(lat.min()), 4), "mean": round(float(lat.mean()), 4),
                                 "max": round(float(lat.max()), 4), "side": "left" if side > 0 else "right"},
            "T_base_cam": None if o["handheld"] else np.round(T_BASE_ROBOT_CAM.matrix(), 12).tolist(),
            "camera_effects": asdict(fx),
            "motion_blur_px": {"mean": round(float(blur.mean()), 4), "max": round(float(blur.max()), 4)},
            "movers": movers}


def _axis_yaw(R: np.ndarray) -> float:
    """Heading (rad) of the optical axis in the floor plane."""
    return float(np.arctan2(R[1, 2], R[0, 2]))


def _min_distance(a: Scene, b: Scene):
    return lambda p: np.minimum(a.distance(p), b.distance(p))
