"""build_map end to end on procedural recordings, the map commands, bad input."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.cli.main import main
from cloudvision_vps.mapstore.build import BuildOptions, build_map
from cloudvision_vps.mapstore.build.poses import trajectory_errors
from cloudvision_vps.mapstore.format import read_map
from cloudvision_vps.mapstore.readers import RecordingError, read_recording

from synth import Room, write_7scenes, write_folder, write_kitti


@pytest.fixture(scope="module")
def room():
    return Room()


@pytest.fixture(scope="module")
def kitti_dir(tmp_path_factory, room):
    root = tmp_path_factory.mktemp("kitti")
    write_kitti(root, room, n=6, baseline=0.3)
    return root


def test_lidar_map_points_on_surfaces_and_covisibility(kitti_dir, room):
    opt = BuildOptions(every=2)
    m = build_map(read_recording(kitti_dir, "kitti"), opt)
    assert m.points.dtype == np.float32 and m.intensity.shape == (m.num_points,)
    assert [im.name for im in m.images] == ["000000.png", "000002.png", "000004.png"]
    # voxel centroids of exact scans: on the walls within a fraction of the voxel
    assert np.median(room.distance(m.points)) < 0.01
    assert len(m.points) < opt.stats["num_points"] * 1.01
    per_image = np.diff(m.covis_indptr)
    assert np.all(per_image > 200)
    # every co-visible point projects into its image
    for i, im in enumerate(m.images):
        _, ok = im.camera.project(im.T_map_cam.inverse().transform(m.points[m.covisible(i)]))
        assert ok.all()
    m.validate()
    rec = read_recording(kitti_dir, "kitti")
    raw = build_map(rec, BuildOptions(raw=True, every=3, remove_dynamic=False))
    assert raw.num_points == sum(len(f.lidar.load()[0]) for f in rec.frames) > m.num_points
    assert raw.metadata["build"]["voxel_used"] is None


def test_kiss_icp_recovers_the_trajectory(tmp_path, room):
    """On exact synthetic rings point-to-point ICP under-estimates the first steps (planes
    slide); the frame-to-frame motion then locks on. Full numbers on the synthetic world are
    in the report."""
    T_true = write_kitti(tmp_path, room, n=12, step=0.15)
    rec = read_recording(tmp_path, "kitti")
    m = build_map(rec, BuildOptions(poses="kiss-icp", every=1))
    T_est = [im.T_map_cam for im in m.images]
    assert T_est[0].distance(T_true[0])[0] < 1e-6  # anchored at the given first pose
    err = trajectory_errors(T_est, T_true)
    assert err["ate_max_m"] < 0.3 and err["rot_max_deg"] < 1.0, err
    no_motion = trajectory_errors([T_true[0]] * 12, T_true)
    assert err["ate_rmse_m"] < 0.25 * no_motion["ate_rmse_m"]
    for i in range(6, 11):  # relative motion, once locked on: within 1.5 cm per 15 cm step
        rel_est = T_est[i].inverse() @ T_est[i + 1]
        rel_true = T_true[i].inverse() @ T_true[i + 1]
        assert rel_est.distance(rel_true)[0] < 0.015


def test_depth_map_flying_filter_reduces_bias(tmp_path, room):
    write_7scenes(tmp_path, room, n=3)
    rec = read_recording(tmp_path, "7scenes", depth_intrinsics=(146.25, 146.25, 80, 60))
    m = build_map(rec, BuildOptions(every=2, voxel=0.02))
    assert [im.name for im in m.images] == ["frame-000000.color.png", "frame-000002.color.png"]
    assert m.images[0].camera.fx == 525 and m.intensity is None
    d = room.distance(m.points)
    assert np.median(d) < 0.01 and np.percentile(d, 99) < 0.05


def test_folder_map(tmp_path, room):
    write_folder(tmp_path, room, n=3)
    m = build_map(read_recording(tmp_path, "folder"), BuildOptions(min_dist=0.9))
    assert m.num_images == 2 and m.num_points > 1000
    assert np.percentile(room.distance(m.points), 99) < 0.03


def test_non_rigid_pose_is_rejected(kitti_dir):
    rec = read_recording(kitti_dir, "kitti")
    rec.frames[1].T_world_cam = None
    with pytest.raises(RecordingError, match="000001.png: frame has no pose"):
        build_map(rec)


def test_cli_build_info_show(kitti_dir, tmp_path, capsys):
    out = tmp_path / "map"
    rc = main(["map", "build", str(kitti_dir), "--format", "kitti", "--out", str(out),
               "--frames", "0:5", "--every", "2", "--voxel", "0.1", "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "points" in text and "peak memory" in text
    m = read_map(out)
    assert m.num_images == 3 and m.metadata["build"]["voxel_used"] == 0.1
    assert m.metadata["build"]["num_frames"] == 5
    assert main(["map", "info", str(out), "--json"]) == 0
    assert '"images": 3' in capsys.readouterr().out
    png = tmp_path / "bev.png"
    assert main(["map", "show", str(out), "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert main(["map", "show", str(out), "--out", str(tmp_path / "ov.png"), "--overlay", "1"]) == 0
    # an existing map is not replaced without --overwrite; the old one stays intact
    rc = main(["map", "build", str(kitti_dir), "--format", "kitti", "--out", str(out), "--no-progress"])
    assert rc == 2 and read_map(out).num_images == 3


def test_cli_bad_input_names_the_file(kitti_dir, tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    for p in kitti_dir.iterdir():
        (bad / p.name).symlink_to(p)
    (bad / "poses.txt").unlink()
    lines = (kitti_dir / "poses.txt").read_text().splitlines()
    v = np.array(lines[3].split(), float)
    v[:3] *= 2.0
    lines[3] = " ".join(map(str, v))
    (bad / "poses.txt").write_text("\n".join(lines))
    out = tmp_path / "map"
    assert main(["map", "build", str(bad), "--format", "kitti", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "poses.txt:4: pose is not a rigid transform" in err
    assert not out.exists()
