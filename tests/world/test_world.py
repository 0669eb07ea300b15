"""The synthetic world: files, formats, geometry consistency, determinism (tiny worlds)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose

pytest.importorskip("open3d")
cv2 = pytest.importorskip("cv2")

from cloudvision_vps.world import generate_world, load_scene  # noqa: E402

TINY = dict(scout_frames=5, robot_frames=4, image_scale=0.25)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """A tiny noise-free small world (160 x 120) with the 7-Scenes RGB-D copy."""
    out = tmp_path_factory.mktemp("world") / "w"
    return generate_world("small", out, seed=3, noise=False, rgbd=True, **TINY)


def _calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, vals = line.split(":", 1)
        out[key] = np.array(vals.split(), float).reshape(3, 4)
    return out


def _kitti_poses(path: Path) -> list[Pose]:
    M = np.loadtxt(path, ndmin=2)
    assert M.shape[1] == 12
    return [Pose.from_matrix(m.reshape(3, 4)) for m in M]


def test_output_layout(world):
    meta = json.loads((world / "world.json").read_text())
    assert meta["scenario"] == "small" and meta["seed"] == 3
    assert meta["counts"]["scout_frames"] == 5 and meta["counts"]["robot_frames"] == 4
    assert "NOT the identity" in meta["conventions"]["scout_poses"]
    for rel in ("scene/mesh.ply", "scene/atlas.png", "scene/tri_uv.npy", "scout/calib.txt",
                "scout/poses.txt", "scout/times.txt", "robot/camera.json", "robot/poses.txt",
                "robot/times.txt", "scout_rgbd/camera-intrinsics.txt"):
        assert (world / rel).is_file(), rel
    assert len(list((world / "scout" / "image_2").glob("*.png"))) == 5
    assert len(list((world / "scout" / "velodyne").glob("*.bin"))) == 5
    assert len(list((world / "robot" / "images").glob("*.png"))) == 4
    assert len(list(world.glob("scout_rgbd/frame-*.depth.png"))) == 5


def test_kitti_files_parse(world):
    cal = _calib(world / "scout" / "calib.txt")
    assert sorted(cal) == ["P0", "P1", "P2", "P3", "Tr"]
    K = cal["P2"][:, :3]
    assert np.allclose(cal["P2"][:, 3], 0) and K[0, 0] > 0 and K[2, 2] == 1
    T_cam_lidar = Pose.from_matrix(cal["Tr"])
    assert T_cam_lidar.distance(Pose.identity())[0] > 0.05          # a real, non-identity mount
    poses = _kitti_poses(world / "scout" / "poses.txt")
    assert len(poses) == 5
    assert poses[0].distance(Pose.identity())[0] > 1.0               # world frame, not frame 0
    times = np.loadtxt(world / "scout" / "times.txt")
    assert np.allclose(np.diff(times), 0.1)
    scan = np.fromfile(world / "scout" / "velodyne" / "000000.bin", np.float32).reshape(-1, 4)
    assert 16 * 1800 * 0.9 < len(scan) <= 16 * 1800
    assert 0 <= scan[:, 3].min() and scan[:, 3].max() <= 1
    el = np.rad2deg(np.arctan2(scan[:, 2], np.hypot(scan[:, 0], scan[:, 1])))
    assert np.allclose(np.unique(np.round(el, 3)), np.linspace(-15, 15, 16), atol=1e-2)


def test_kitti_reader_agrees(world):
    kitti = pytest.importorskip("cloudvision_vps.mapstore.readers.kitti")
    rec = kitti.read_kitti(world / "scout")
    poses = _kitti_poses(world / "scout" / "poses.txt")
    assert len(rec.frames) == 5
    for f, T in zip(rec.frames, poses):
        assert np.abs(f.T_world_cam.matrix() - T.matrix()).max() < 1e-8   # no re-basing to frame 0


def _ray_triangle_depth(o, d, V, F):
    """Independent numpy Moeller-Trumbore: nearest hit parameter per ray (inf: none)."""
    A, B, C = V[F[:, 0]].astype(float), V[F[:, 1]].astype(float), V[F[:, 2]].astype(float)
    e1, e2 = B - A, C - A
    best = np.full(len(d), np.inf)
    for i, di in enumerate(d):
        p = np.cross(di, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - A
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ di) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        if np.any(hit):
            best[i] = t[hit].min()
    return best


def test_rendered_depth_matches_geometry(world):
    scene = load_scene(world)
    cam = Camera.from_dict(json.loads((world / "world.json").read_text())["scout"]["camera"])
    T = _kitti_poses(world / "scout" / "poses.txt")[2]
    rgb, depth = scene.render(cam, T)
    assert rgb.shape == (cam.height, cam.width, 3) and rgb.dtype == np.uint8
    assert depth.shape == (cam.height, cam.width) and depth.dtype == np.float32
    assert rgb.std() > 10                                             # textured, not flat
    assert np.array_equal(depth, scene.render_depth(cam, T))
    rng = np.random.default_rng(0)
    uv = np.stack([rng.integers(0, cam.width, 60), rng.integers(0, cam.height, 60)], -1)
    rays = cam.unproject(uv.astype(float)) @ T.R.T                   # camera z = 1
    z_ref = _ray_triangle_depth(T.t, rays, scene.vertices, scene.triangles)
    z = depth[uv[:, 1], uv[:, 0]]
    assert np.all(np.isfinite(z_ref))
    assert np.max(np.abs(z - z_ref)) < 1e-3
    # the 7-Scenes copy holds the same depth in millimetres
    mm = cv2.imread(str(world / "scout_rgbd" / "frame-000002.depth.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16
    assert np.max(np.abs(mm / 1000.0 - depth)) <= 0.0005 + 1e-6


def test_lidar_lands_on_rendered_depth(world):
    scene = load_scene(world)
    cal = _calib(world / "scout" / "calib.txt")
    T_cam_lidar = Pose.from_matrix(cal["Tr"])
    poses = _kitti_poses(world / "scout" / "poses.txt")
    # full resolution so one pixel is small
    cam = Camera.from_K(cal["P2"][:, :3], 160, 120).scaled(4.0)
    for i in (0, 3):
        pts = np.fromfile(world / "scout" / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
        p_cam = T_cam_lidar.transform(pts[:, :3])
        uv, ok = cam.project(p_cam)
        assert ok.sum() > 1000
        depth = scene.render_depth(cam, poses[i])
        # the point's 2 x 2 pixel neighbourhood (within 1 px); inverse depth is bilinear in
        # (u, v) on a plane, so interpolating it is exact away from depth edges
        x0 = np.clip(np.floor(uv[ok]).astype(int), 0, [cam.width - 2, cam.height - 2])
        f = uv[ok] - x0
        nb = np.stack([depth[x0[:, 1] + a, x0[:, 0] + b] for a in (0, 1) for b in (0, 1)], -1)
        w = np.stack([(1 - f[:, 1]) * (1 - f[:, 0]), (1 - f[:, 1]) * f[:, 0],
                      f[:, 1] * (1 - f[:, 0]), f[:, 1] * f[:, 0]], -1)
        smooth = (nb.min(1) > 0) & (nb.max(1) - nb.min(1) < 0.015)     # not at a depth edge
        z_img = 1.0 / np.sum(w / np.where(nb > 0, nb, 1.0), 1)
        err = (p_cam[ok, 2] - z_img)[smooth]         # > 0: behind the visible surface
        assert smooth.mean() > 0.8
        on = np.abs(err) <= 0.01
        assert on.mean() > 0.95 and np.median(np.abs(err)) < 1e-4
        # the rest are points the LiDAR sees and the camera (14 cm lower) does not: behind
        # the rendered surface, never in front of it
        assert np.all(err > -0.01)


def test_robot_run(world):
    meta = json.loads((world / "world.json").read_text())
    cam = Camera.from_dict(json.loads((world / "robot" / "camera.json").read_text()))
    assert cam != Camera.from_dict(meta["scout"]["camera"])          # its own intrinsics
    rows = [r.split() for r in (world / "robot" / "poses.txt").read_text().splitlines()]
    assert [r[0] for r in rows] == [f"{i:06d}.png" for i in range(4)]
    for r in rows:
        q = np.array(r[4:8], float)
        assert abs(np.linalg.norm(q) - 1) < 1e-6
    im = cv2.imread(str(world / "robot" / "images" / "000000.png"))
    assert im.shape == (cam.height, cam.width, 3)
    lat = meta["robot"]["lateral_offset_m"]
    assert 0.0 < lat["mean"] and lat["max"] <= 1.0 + 1e-9
    # each robot frame is rendered from its ground-truth pose
    scene = load_scene(world, "robot")
    name, *vals = rows[1]
    T = Pose.from_quat_xyzw(np.array(vals[3:7], float), np.array(vals[:3], float))
    rgb, _ = scene.render(cam, T)
    assert rgb.shape == im.shape


def test_same_seed_identical_files(tmp_path):
    opts = dict(scout_frames=3, robot_frames=2, image_scale=0.2)
    a = generate_world("small", tmp_path / "a", seed=5, **opts)
    b = generate_world("small", tmp_path / "b", seed=5, **opts)
    c = generate_world("small", tmp_path / "c", seed=6, **opts)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert (a / "scout/poses.txt").read_bytes() != (c / "scout/poses.txt").read_bytes()


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="valid: .*office.*small"):
        generate_world("nope", tmp_path / "x")
    with pytest.raises(ValueError, match="unknown world option"):
        generate_world("small", tmp_path / "x", bogus=1)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        generate_world("small", tmp_path / "full", overwrite=True, **TINY)
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine"
    with pytest.raises(FileNotFoundError):
        load_scene(tmp_path / "full")


def test_office_changed_moves_objects_and_light(tmp_path):
    w = generate_world("office-changed", tmp_path / "oc", seed=1, scout_frames=3, robot_frames=2,
                       image_scale=0.1)
    meta = json.loads((w / "world.json").read_text())
    assert meta["site"]["loop_length_m"] >= 60
    assert meta["robot"]["scene"] == "scene_robot" and len(meta["robot"]["moved_objects"]) >= 3
    assert meta["robot"]["camera_effects"]["exposure"] != 1.0
    a, b = load_scene(w, "scout"), load_scene(w, "robot")
    assert a.triangles.shape == b.triangles.shape
    moved = np.any(np.abs(a.vertices - b.vertices) > 0.1, axis=1).reshape(-1, 3).any(1)
    names = {b.object_names[i] for i in np.unique(b.tri_object[moved])}
    assert names == set(meta["robot"]["moved_objects"])
    assert not np.allclose(a.light_color, b.light_color)


def test_handheld_and_heading_offset(tmp_path):
    w = generate_world("small", tmp_path / "hh", seed=2, scout_frames=3, robot_frames=60,
                       image_scale=0.1, handheld=True, heading_offset_deg=30)
    rows = [r.split() for r in (w / "robot" / "poses.txt").read_text().splitlines()]
    T = [Pose.from_quat_xyzw(np.array(r[4:8], float), np.array(r[1:4], float)) for r in rows]
    z = np.array([p.t[2] for p in T])
    assert np.all((z > 1.1) & (z < 1.6))
    # the optical axis swings up and down (pitch), not just along the floor
    pitch = np.rad2deg(np.arcsin(-np.array([p.R[2, 2] for p in T])))
    assert pitch.max() - pitch.min() > 8


def _axis_yaw_deg(R: np.ndarray) -> float:
    z = R[:, 2]                                       # optical axis in the world
    return float(np.rad2deg(np.arctan2(z[1], z[0])))


def test_heading_offset_turns_the_robot_against_the_scout(tmp_path):
    def run(deg):
        w = generate_world("small", tmp_path / f"h{deg}", seed=4, scout_frames=60, robot_frames=40,
                           image_scale=0.1, heading_offset_deg=deg)
        scout = _kitti_poses(w / "scout" / "poses.txt")
        rows = [r.split() for r in (w / "robot" / "poses.txt").read_text().splitlines()]
        robot = [Pose.from_quat_xyzw(np.array(r[4:8], float), np.array(r[1:4], float)) for r in rows]
        C = np.array([p.t for p in scout])
        diffs = []
        for p in robot:
            near = scout[int(np.argmin(np.linalg.norm(C - p.t, axis=1)))]
            d = _axis_yaw_deg(p.R) - _axis_yaw_deg(near.R)
            diffs.append((d + 180) % 360 - 180)
        return np.abs(np.array(diffs))

    base, turned = run(0), run(30)
    # heading noise and the tight ellipse give a few degrees; the offset adds up to 30
    assert np.median(base) < 10
    assert np.median(turned) > np.median(base) + 8 and turned.max() < 75


def test_distorted_robot_camera_and_motion_blur(tmp_path):
    w = generate_world("small", tmp_path / "d", seed=1, scout_frames=3, robot_frames=20,
                       image_scale=0.2, robot_distortion=True, motion_blur=True, handheld=True)
    cam = Camera.from_dict(json.loads((w / "robot" / "camera.json").read_text()))
    assert cam.model == "OPENCV" and not cam.is_pinhole
    meta = json.loads((w / "world.json").read_text())
    assert meta["robot"]["motion_blur_px"]["max"] > 1.0
    name, *vals = (w / "robot" / "poses.txt").read_text().splitlines()[5].split()
    T = Pose.from_quat_xyzw(np.array(vals[3:7], float), np.array(vals[:3], float))
    scene = load_scene(w, "robot")
    depth = scene.render_depth(cam, T)
    v, u = np.nonzero(depth > 0)
    pick = np.linspace(0, len(u) - 1, 300).astype(int)
    uv = np.stack([u[pick], v[pick]], -1).astype(float)
    p_cam = cam.unproject(uv) * depth[v[pick], u[pick], None]
    # back-projected through the distortion model, every pixel lands on the surfaces
    assert np.max(scene.distance(T.transform(p_cam))) < 2e-3
    uv2, ok = cam.project(p_cam)
    assert ok.all() and np.abs(uv2 - uv).max() < 1e-6
