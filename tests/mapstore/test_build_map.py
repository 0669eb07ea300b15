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


def _turning_tum(root, room, depth_after_s: float) -> None:
    """A TUM folder whose camera turns 20 deg per 0.1 s about the vertical; each depth image is
    rendered where the camera was ``depth_after_s`` after its colour image (as a Kinect's
    depth and colour are read at different times) and stamped so."""
    import cv2

    from cloudvision_vps.geometry import Camera, Pose, interpolate_poses, so3_exp
    from synth import T_CAM_LIDAR, texture_png

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    cam = Camera.pinhole(160, 120, 131.25, 131.25, 79.875, 59.875)
    ts = 100.0 + 0.1 * np.arange(5)
    T = [Pose(so3_exp(np.array([0, 0, np.radians(20.0 * i)])), [0.0, 0.5, 1.4]) @ T_CAM_LIDAR.inverse()
         for i in range(5)]
    rgb, dep, gt = [], [], []
    for i, t in enumerate(ts[:-1]):
        (root / "rgb" / f"{t:.6f}.png").write_bytes(texture_png(i))
        td = t + depth_after_s
        d = room.depth(cam, interpolate_poses(ts, T, np.array([td]))[0])
        cv2.imwrite(str(root / "depth" / f"{td:.6f}.png"), np.round(d * 5000).astype(np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep.append(f"{td:.6f} depth/{td:.6f}.png")
    for t, T_wc in zip(ts, T):
        gt.append(f"{t:.6f} " + " ".join(f"{x:.9f}" for x in [*T_wc.t, *T_wc.quat_xyzw()]))
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(dep) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")


def test_depth_time_offset_places_depth_at_its_own_time_stamp(tmp_path, room):
    """15 ms between a depth image and its colour image at 200 deg/s is 3 deg: placed at the
    colour image's pose (the default), the points land centimetres off the walls (median
    6.5 cm here); with ``depth_time_offset`` (0: the depth's own stamp, -0.015: the colour's)
    on them."""
    _turning_tum(tmp_path, room, 0.015)
    rec = read_recording(tmp_path, "tum-rgbd", depth_intrinsics=(131.25, 131.25, 79.875, 59.875))
    assert rec.frames[0].depth.timestamp - rec.frames[0].timestamp == pytest.approx(0.015)

    def median_off_walls(**kw) -> float:
        m = build_map(rec, BuildOptions(every=2, voxel=0.02, pose_check=False, **kw))
        return float(np.median(room.distance(m.points)))

    at_stamp, at_colour = median_off_walls(depth_time_offset=0.0), median_off_walls()
    assert at_stamp < 0.01 and at_colour > 5 * at_stamp, (at_stamp, at_colour)
    assert median_off_walls(depth_time_offset=-0.015) == pytest.approx(at_colour, abs=1e-4)
    out = tmp_path / "map"  # the same from the command line
    assert main(["map", "build", str(tmp_path), "--format", "tum-rgbd", "--out", str(out),
                 "--depth-intrinsics", "131.25,131.25,79.875,59.875", "--depth-time-offset", "0",
                 "--every", "2", "--voxel", "0.02", "--no-pose-check", "--no-progress"]) == 0
    assert np.median(room.distance(read_map(out).points)) == pytest.approx(at_stamp, abs=1e-4)
