"""Maps from the synthetic world (KITTI layout and RGB-D layout) and from a bag, via the CLI."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.cli.main import main
from cloudvision_vps.mapstore.format import read_map

from synth import Room
from test_rosbag import write_bag


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    gen = pytest.importorskip("cloudvision_vps.world")
    out = tmp_path_factory.mktemp("world") / "w"
    gen.generate_world("small", out, seed=0, rgbd=True, image_scale=0.25, scout_frames=8,
                       robot_frames=2)
    return out


def test_world_lidar_map(world, tmp_path):
    out = tmp_path / "map"
    assert main(["map", "build", str(world / "scout"), "--format", "kitti", "--out", str(out),
                 "--every", "2", "--no-progress"]) == 0
    m = read_map(out)
    scene = pytest.importorskip("cloudvision_vps.world").load_scene(world)
    assert m.num_images == 4 and np.median(scene.distance(m.points)) < 0.01
    # co-visible points agree with the ray-cast depth of each database image
    for i, im in enumerate(m.images):
        pc = im.T_map_cam.inverse().transform(m.points[m.covisible(i)])
        uv, ok = im.camera.project(pc)
        assert ok.all()
        depth = scene.render_depth(im.camera, im.T_map_cam)
        u, v = np.rint(uv).astype(int).T
        agree = np.abs(depth[v.clip(0, im.camera.height - 1), u.clip(0, im.camera.width - 1)] - pc[:, 2]) < 0.1
        assert agree.mean() > 0.9


def test_world_rgbd_map(world, tmp_path):
    out = tmp_path / "map"
    assert main(["map", "build", str(world / "scout_rgbd"), "--format", "7scenes", "--out", str(out),
                 "--every", "4", "--camera", "PINHOLE:131.25,131.25,79.875,59.875",
                 "--depth-intrinsics", "131.25,131.25,79.875,59.875", "--no-progress"]) == 0
    m = read_map(out)
    scene = pytest.importorskip("cloudvision_vps.world").load_scene(world)
    assert m.num_images == 2 and m.images[0].camera.fx == 131.25
    assert np.median(scene.distance(m.points)) < 0.005


def test_rosbag_map_via_cli(tmp_path, capsys):
    bag = tmp_path / "rec"
    write_bag(bag, 2, Room(), n=4)
    out = tmp_path / "map"
    assert main(["map", "build", str(bag), "--format", "rosbag", "--out", str(out), "--no-progress"]) == 0
    m = read_map(out)
    assert m.num_images == 3 and m.num_points > 1000
    assert main(["map", "info", str(out)]) == 0
    assert "images 3" in capsys.readouterr().out
