"""Training pairs for the dense CNN: two rendered views of a synthetic world and the pixel
correspondences between them (from the rendered depths and the known poses).

A pair is view A at a pose near the world's scout/robot trajectories and view B = A moved by a
random rigid motion (``PairConfig.max_baseline_m``, ``max_rotation_deg``). Both views are
rendered as a ``crop_hw`` window of a full-resolution camera (focal length ``525 * scale`` at
640 x 480, ``scale`` drawn from ``focal_scale``), so textures appear at the scale the engine
sees them at 640 x 480. Correspondences: every pixel of A with a depth is back-projected,
moved into B and projected; it is valid when it lands inside B and B's depth there agrees
(occlusion test, ``depth_tolerance``).

Pixel convention: OpenCV (the centre of the top-left pixel is (0, 0)).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PairConfig:
    crop_hw: tuple[int, int] = (192, 256)      # rendered window (H, W), pixels
    focal_scale: tuple[float, float] = (0.8, 1.2)  # focal = 525 * U(range) (640 x 480 camera)
    base_jitter_m: float = 0.3                  # view A: trajectory pose moved by up to this
    base_yaw_deg: float = 40.0                  # ... and turned about the vertical by up to this
    max_baseline_m: float = 0.6                 # view B: A moved by up to this (camera frame)
    max_rotation_deg: float = 10.0              # ... and rotated by up to this
    min_depth_m: float = 0.3                    # reject views closer than this to a surface
    min_valid: float = 0.3                      # reject pairs with fewer valid correspondences
    depth_tolerance: tuple[float, float] = (0.02, 0.02)  # |z - z_B| < a + b * z_B (m)
    max_tries: int = 20                         # per pair before giving up


@dataclass(frozen=True)
class Pair:
    """rgb_a, rgb_b (H, W, 3) uint8; uv_b (H, W, 2) float32 = where each pixel of A lands in B
    (OpenCV pixels); valid (H, W) bool; T_a_b the relative pose (B's camera frame into A's)."""

    rgb_a: np.ndarray
    rgb_b: np.ndarray
    uv_b: np.ndarray
    valid: np.ndarray
    T_a_b: Pose


def read_world_poses(world_dir: str | Path) -> list[Pose]:
    """The scout (KITTI ``scout/poses.txt``) and robot (``robot/poses.txt``) T_world_cam poses."""
    world_dir = Path(world_dir)
    poses: list[Pose] = []
    scout = world_dir / "scout" / "poses.txt"
    if scout.is_file():
        rows = np.loadtxt(scout, ndmin=2)
        if rows.shape[1] != 12:
            raise ValueError(f"{scout}: expected 12 numbers per line, got {rows.shape[1]}")
        for r in rows:
            T = np.eye(4)
            T[:3] = r.reshape(3, 4)
            poses.append(Pose.from_matrix(T, check=False))
    robot = world_dir / "robot" / "poses.txt"
    if robot.is_file():
        for line_no, line in enumerate(robot.read_text().splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != 8:
                raise ValueError(f"{robot}:{line_no}: expected 'name tx ty tz qx qy qz qw'")
            v = np.array(parts[1:], dtype=np.float64)
            poses.append(Pose.from_quat_xyzw(v[3:], v[:3]))
    if not poses:
        raise ValueError(f"{world_dir}: no scout/poses.txt or robot/poses.txt poses")
    return poses


def _rotation(axis: np.ndarray, angle_rad: float) -> Pose:
    axis = axis / np.linalg.norm(axis)
    return Pose.exp(np.concatenate([np.zeros(3), axis * angle_rad]))


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / max(np.linalg.norm(v), 1e-9)


def crop_camera(focal: float, crop_hw: tuple[int, int], rng: np.random.Generator) -> Camera:
    """A pinhole camera that renders a random ``crop_hw`` window of a 640 x 480 image."""
    h, w = crop_hw
    x0 = rng.uniform(0, max(640 - w, 0))
    y0 = rng.uniform(0, max(480 - h, 0))
    return Camera.pinhole(w, h, focal, focal, 319.5 - x0, 239.5 - y0)


def correspondences(camera_a: Camera, depth_a: np.ndarray, camera_b: Camera, depth_b: np.ndarray,
                    T_b_a: Pose, tolerance: tuple[float, float] = (0.02, 0.02)
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Where the pixels of A land in B: uv_b (H, W, 2) float32 and valid (H, W) bool.

    depth_a (H, W), depth_b (H_b, W_b) float32 z-depths in metres (0 = no hit); T_b_a maps A's
    camera frame into B's. Valid = depth in A, in front of and inside B, and not occluded in B.
    """
    h, w = depth_a.shape
    if depth_a.shape != (camera_a.height, camera_a.width):
        raise ValueError(f"depth_a is {depth_a.shape}, camera A is {camera_a.height}x{camera_a.width}")
    if depth_b.shape != (camera_b.height, camera_b.width):
        raise ValueError(f"depth_b is {depth_b.shape}, camera B is {camera_b.height}x{camera_b.width}")
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([u.ravel(), v.ravel()], -1)
    z = depth_a.reshape(-1).astype(np.float64)
    uv_b, ok = transfer(camera_a.unproject(uv) * z[:, None], camera_b, depth_b, T_b_a, tolerance)
    return uv_b.reshape(h, w, 2), (ok & (z > 0)).reshape(h, w)


def transfer(points_a: np.ndarray, camera_b: Camera, depth_b: np.ndarray, T_b_a: Pose,
             tolerance: tuple[float, float] = (0.02, 0.02)) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) of A's camera frame -> (uv_b (N, 2) float32, valid (N,) bool): in front
    of and inside B, and B's depth there agrees (occlusion test)."""
    points_b = T_b_a.transform(points_a)
    uv_b, ok = camera_b.project(points_b)
    uv_b = np.clip(np.nan_to_num(uv_b, nan=-1e6), -1e6, 1e6)  # behind B / no depth: invalid
    ib = np.clip(np.round(uv_b[:, 1]).astype(int), 0, camera_b.height - 1)
    jb = np.clip(np.round(uv_b[:, 0]).astype(int), 0, camera_b.width - 1)
    zb = depth_b[ib, jb].astype(np.float64)
    ok &= (zb > 0) & (np.abs(points_b[:, 2] - zb) < tolerance[0] + tolerance[1] * zb)
    return uv_b.astype(np.float32), ok


def sample_pair(scene, base_poses: list[Pose], rng: np.random.Generator,
                conf: PairConfig = PairConfig()) -> Pair | None:
    """One random pair of views of ``scene`` (a ``cloudvision_vps.world`` Scene); None after
    ``conf.max_tries`` rejected draws."""
    for _ in range(conf.max_tries):
        T_world_base = base_poses[int(rng.integers(len(base_poses)))]
        # A: jitter the trajectory pose (translation, then a turn about the world's vertical
        # expressed in the camera frame).
        up_cam = T_world_base.R.T @ np.array([0.0, 0.0, 1.0])
        turn = _rotation(up_cam, np.deg2rad(rng.uniform(-conf.base_yaw_deg, conf.base_yaw_deg)))
        shift = Pose.from_Rt(np.eye(3), rng.uniform(-1, 1, 3) * conf.base_jitter_m * [1, 0.3, 1])
        T_world_a = T_world_base @ shift @ turn
        # B: a random rigid motion of A.
        t = _random_unit(rng) * rng.uniform(0.02, conf.max_baseline_m)
        r = _rotation(_random_unit(rng), np.deg2rad(rng.uniform(0, conf.max_rotation_deg)))
        T_a_b = Pose.from_Rt(r.R, t)
        T_world_b = T_world_a @ T_a_b
        focal = 525.0 * rng.uniform(*conf.focal_scale)
        cam_a = crop_camera(focal, conf.crop_hw, rng)
        cam_b = crop_camera(focal * rng.uniform(0.9, 1.1), conf.crop_hw, rng)
        rgb_a, depth_a = scene.render(cam_a, T_world_a)
        if (depth_a <= 0).mean() > 0.05 or depth_a[depth_a > 0].min() < conf.min_depth_m:
            continue
        rgb_b, depth_b = scene.render(cam_b, T_world_b)
        if (depth_b <= 0).mean() > 0.05 or depth_b[depth_b > 0].min() < conf.min_depth_m:
            continue
        uv_b, valid = correspondences(cam_a, depth_a, cam_b, depth_b, T_a_b.inverse(),
                                      conf.depth_tolerance)
        if valid.mean() < conf.min_valid:
            continue
        return Pair(rgb_a, rgb_b, uv_b, valid, T_a_b)
    return None


def make_pairs(world_dirs: list[Path], num_pairs: int, seed: int,
               conf: PairConfig = PairConfig()) -> list[Pair]:
    """``num_pairs`` pairs spread evenly over the worlds; deterministic given ``seed``."""
    from cloudvision_vps.world import load_scene

    if not world_dirs:
        raise ValueError("make_pairs: no world folders")
    rng = np.random.default_rng(seed)
    pairs: list[Pair] = []
    for k, world in enumerate(world_dirs):
        scene = load_scene(Path(world))
        poses = read_world_poses(world)
        want = num_pairs * (k + 1) // len(world_dirs) - len(pairs)
        got = 0
        while got < want:
            pair = sample_pair(scene, poses, rng, conf)
            if pair is None:
                raise RuntimeError(f"{world}: no valid view pair in {conf.max_tries} draws")
            pairs.append(pair)
            got += 1
        logger.info("%s: %d pairs", world, got)
    return pairs
