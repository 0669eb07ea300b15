"""Readers: KITTI, 7-Scenes, TUM RGB-D and generic folders on procedural recordings."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.mapstore.readers import RecordingError, read_recording

from synth import CAM, T_CAM_LIDAR, Room, write_7scenes, write_folder, write_kitti, write_tum


@pytest.fixture(scope="module")
def room():
    return Room()


def _close(a: Pose, b: Pose, tol=1e-6):
    dt, dr = a.distance(b)
    assert dt < tol and dr < 1e-3, (a, b)


def test_kitti_with_stereo_baseline(tmp_path, room):
    T_true = write_kitti(tmp_path, room, n=3, baseline=0.54)
    rec = read_recording(tmp_path, "kitti")
    assert len(rec) == 3 and rec.kind == "lidar" and rec.has_poses
    assert rec.frames[0].camera == CAM
    for f, T in zip(rec.frames, T_true):
        _close(f.T_world_cam, T)
        _close(f.lidar.T_cam_lidar, T_CAM_LIDAR)
        _close(f.lidar.T_world_lidar, T @ T_CAM_LIDAR)
    pts, inten = rec.frames[1].lidar.load()
    assert pts.dtype == np.float32 and pts.shape[1] == 3 and inten.shape == (len(pts),)
    # the scan, moved to the world, lies on the room's surfaces
    d = room.distance(rec.frames[1].lidar.T_world_lidar.transform(pts))
    assert np.percentile(d, 99) < 1e-3
    assert rec.frames[2].timestamp == pytest.approx(0.2)


def test_kitti_bad_input(tmp_path, room):
    write_kitti(tmp_path, room, n=3)
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    bad = np.array(lines[1].split(), float)
    bad[0] *= 1.5  # not a rotation any more
    (tmp_path / "poses.txt").write_text("\n".join([lines[0], " ".join(map(str, bad)), lines[2]]))
    with pytest.raises(RecordingError, match=r"poses.txt:2: pose is not a rigid transform"):
        read_recording(tmp_path, "kitti")
    (tmp_path / "poses.txt").write_text("\n".join(lines[:2]))
    with pytest.raises(RecordingError, match=r"poses.txt: has 2 poses for 3 frames"):
        read_recording(tmp_path, "kitti")
    (tmp_path / "poses.txt").write_text("\n".join(lines))
    (tmp_path / "velodyne" / "000001.bin").write_bytes(b"")
    rec = read_recording(tmp_path, "kitti")
    with pytest.raises(RecordingError, match=r"000001.bin: scan is empty"):
        rec.frames[1].lidar.load()
    (tmp_path / "image_2" / "000002.png").unlink()
    with pytest.raises(RecordingError, match=r"image_2: has 2 images for 3 scans"):
        read_recording(tmp_path, "kitti")
    with pytest.raises(RecordingError, match="recording folder not found"):
        read_recording(tmp_path / "nope", "kitti")


def test_kitti_tum_pose_override(tmp_path, room):
    T_true = write_kitti(tmp_path, room, n=3)
    lines = [f"{0.1 * i:.3f} " + " ".join(map(str, [*T.t, *T.quat_xyzw()])) for i, T in enumerate(T_true)]
    (tmp_path / "slam.txt").write_text("\n".join(lines))
    rec = read_recording(tmp_path, "kitti", poses=tmp_path / "slam.txt")
    for f, T in zip(rec.frames, T_true):
        _close(f.T_world_cam, T, 1e-6)


def test_7scenes_uses_depth_intrinsics(tmp_path, room):
    T_true = write_7scenes(tmp_path, room, n=2)
    rec = read_recording(tmp_path, "7scenes", depth_intrinsics=(146.25, 146.25, 80, 60))
    f = rec.frames[0]
    assert rec.kind == "depth" and f.name == "frame-000000.color.png"
    assert f.camera == Camera.pinhole(160, 120, 525, 525, 320, 240)  # the nominal colour camera
    assert f.depth.camera.fx == 146.25
    d = f.depth.load()
    assert d.dtype == np.float32 and d.shape == (120, 160) and 0.5 < np.median(d) < 15
    _close(f.T_world_cam, T_true[0], 1e-6)
    # defaults: 585 (the 7-Scenes depth camera) unless camera-intrinsics.txt says otherwise
    assert read_recording(tmp_path, "7scenes").frames[0].depth.camera.fx == 585
    (tmp_path / "camera-intrinsics.txt").write_text("100 0 80\n0 100 60\n0 0 1\n")
    assert read_recording(tmp_path, "7scenes").frames[0].depth.camera.fx == 100


def test_7scenes_bad_input(tmp_path, room):
    write_7scenes(tmp_path, room, n=2)
    (tmp_path / "frame-000001.depth.png").unlink()
    with pytest.raises(RecordingError, match=r"frame-000001.depth.png: depth image not found"):
        read_recording(tmp_path, "7scenes")
    write_7scenes(tmp_path, room, n=2)
    (tmp_path / "frame-000001.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(RecordingError, match=r"frame-000001.pose.txt: pose must be a 4x4"):
        read_recording(tmp_path, "7scenes")
    write_7scenes(tmp_path, room, n=2)
    (tmp_path / "frame-000001.depth.png").write_bytes(b"not a png")
    rec = read_recording(tmp_path, "7scenes")
    with pytest.raises(RecordingError, match=r"frame-000001.depth.png: unreadable depth image"):
        rec.frames[1].depth.load()


def test_tum_rgbd_association_and_interpolation(tmp_path, room):
    T_true = write_tum(tmp_path, room, n=3)
    rec = read_recording(tmp_path, "tum-rgbd")
    assert len(rec) == 3 and rec.kind == "depth"
    f = rec.frames[1]
    assert f.timestamp == pytest.approx(100.1) and f.depth.timestamp == pytest.approx(100.104)
    # groundtruth is stamped 10 ms before the images: the interpolated pose is close, not equal
    dt, _ = f.T_world_cam.distance(T_true[1])
    assert 0.001 < dt < 0.06
    assert 0.5 < np.median(f.depth.load()[f.depth.load() > 0]) < 15
    with pytest.raises(RecordingError, match="no image has a depth image within"):
        read_recording(tmp_path, "tum-rgbd", max_dt=0.001)


def test_folder(tmp_path, room):
    T_true = write_folder(tmp_path, room, n=3)
    rec = read_recording(tmp_path, "folder")
    assert rec.kind == "cloud" and len(rec) == 3
    _close(rec.frames[2].T_world_cam, T_true[2], 1e-6)
    pts, _ = rec.world_cloud()
    assert pts.shape == (20000, 3)
    (tmp_path / "poses.txt").write_text("5.0 0 0 0 0 0 0 2\n6.0 0 0 0 0 0 0 1\n")
    with pytest.raises(RecordingError, match=r"poses.txt:1: pose is not a rigid transform"):
        read_recording(tmp_path, "folder")


def test_unknown_format():
    with pytest.raises(ValueError, match="unknown recording format 'las'; valid"):
        read_recording(".", "las")
