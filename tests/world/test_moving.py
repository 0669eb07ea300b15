"""The moving-objects scenarios: movers in both runs, per-scan ground-truth labels."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cloudvision_vps.geometry import Pose

pytest.importorskip("open3d")
pytest.importorskip("cv2")

from cloudvision_vps.world import generate_world, load_scene  # noqa: E402
from cloudvision_vps.world.movers import SHAPES, MoverSpec, mover_poses  # noqa: E402
from cloudvision_vps.world.trajectory import LoopPath  # noqa: E402


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("moving") / "w"
    return generate_world("small-moving", out, seed=2, scout_frames=8, robot_frames=3, image_scale=0.15)


def _scan(world: Path, i: int):
    pts = np.fromfile(world / "scout" / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)[:, :3]
    lab = np.fromfile(world / "scout" / "labels" / f"{i:06d}.label", np.uint32)
    return pts, lab


def _T_world_lidar(world: Path, i: int) -> Pose:
    M = np.loadtxt(world / "scout" / "poses.txt", ndmin=2)[i].reshape(3, 4)
    T_cam_lidar = Pose.from_matrix(np.array(json.loads((world / "world.json").read_text())["T_cam_lidar"]))
    return Pose.from_matrix(M) @ T_cam_lidar


def test_labels_mark_exactly_the_points_on_movers(world):
    meta = json.loads((world / "world.json").read_text())
    movers = meta["scout"]["movers"]
    assert {m["motion"] for m in movers} == {"with", "oncoming", "crossing"}
    assert meta["robot"]["movers"] and {m["name"] for m in meta["robot"]["movers"]}.isdisjoint(
        m["name"] for m in movers)
    scene = load_scene(world)                      # the static site: no mover in it
    seen = set()
    for i in range(8):
        pts, lab = _scan(world, i)
        assert lab.shape == (len(pts),)
        sem, inst = lab & 0xFFFF, lab >> 16
        assert set(np.unique(sem)) <= {0, 254, 258} and np.all((sem == 0) == (inst == 0))
        p_w = _T_world_lidar(world, i).transform(pts)
        d = scene.distance(p_w)
        static = sem == 0
        assert np.quantile(d[static], 0.99) < 0.04          # static returns lie on the site
        assert np.mean(d[~static] > 0.05) > 0.9             # mover returns mostly off it
        for k in np.unique(inst[inst > 0]):
            m = movers[k - 1]
            assert m["label"] == (254 if m["shape"] == "person" else 258) | (int(k) << 16)
            x, y, yaw = m["poses_xy_yaw"][i]
            q = Pose(np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]]),
                     np.array([x, y, 0.0])).inverse().transform(p_w[inst == k])
            shape, size = SHAPES[m["shape"]]
            tol = 0.05                                       # 1 cm range noise, 3 sigma + margin
            if shape == "box":
                assert np.all(np.abs(q[:, :2]) <= np.array(size[:2]) / 2 + tol)
            else:
                assert np.all(np.hypot(q[:, 0], q[:, 1]) <= size[0] + tol)
            assert np.all((q[:, 2] > -tol) & (q[:, 2] < size[-1] + tol))
            seen.add(m["name"])
    assert "cart-ahead" in seen and "person-beside" in seen


def test_with_movers_keep_their_place_relative_to_the_run(world):
    meta = json.loads((world / "world.json").read_text())
    m = next(m for m in meta["scout"]["movers"] if m["name"] == "person-beside")
    rel = []
    for i in range(8):
        T = _T_world_lidar(world, i)
        x, y, _ = m["poses_xy_yaw"][i]
        rel.append(T.inverse().transform(np.array([[x, y, 0.0]]))[0, :2])
    rel = np.array(rel)
    assert np.ptp(rel, axis=0).max() < 0.15 and 0.4 < np.linalg.norm(rel[0]) < 0.9


def test_crossing_mover_is_away_when_the_run_passes():
    path = LoopPath(np.array([[0, 0], [10, 0], [10, 5], [0, 5.0]]), 0.5)
    t = np.arange(200) / 10.0
    s = 1.0 * t
    lat = np.zeros_like(t)
    spec = MoverSpec("p", "person", "crossing", 8.0, 0.9, 1.0)
    P = mover_poses(spec, path, s, lat, t)
    xy = np.array([T.t[:2] for T in P])
    k = int(np.argmin(np.abs(s - 8.0)))
    xy_run, _, _ = path.at(s)
    assert np.linalg.norm(xy[k] - xy_run[k]) > 0.85              # at the side, not on the path
    assert np.ptp(xy[:, 1]) > 1.7                                # and it does cross
    with pytest.raises(ValueError):
        mover_poses(MoverSpec("p", "person", "teleport", 0, 0), path, s, lat, t)


def test_reader_ignores_labels(world):
    from cloudvision_vps.mapstore.readers.kitti import read_kitti

    rec = read_kitti(world / "scout")
    assert len(rec.frames) == 8 and rec.kind == "lidar"
