"""poses.txt: the 'name tx ty tz qx qy qz qw' layout, round trip and errors."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.client.posesfile import format_pose_line, read_poses, write_poses
from cloudvision_vps.geometry import Pose


def test_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    rows = [(f"{i:06d}.png", Pose.exp(rng.normal(size=6))) for i in range(5)]
    path = write_poses(tmp_path / "poses.txt", rows)
    back = read_poses(path)
    assert list(back) == [n for n, _ in rows]
    for n, T in rows:
        dt, dr = back[n].distance(T)
        assert dt < 1e-6 and dr < 1e-5
    first = path.read_text().splitlines()[0].split()
    q = rows[0][1].quat_xyzw()
    assert first[0] == "000000.png" and np.allclose([float(x) for x in first[4:]], q, atol=1e-8)


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="white space"):
        format_pose_line("a b.png", Pose.identity())
    p = tmp_path / "p.txt"
    p.write_text("# comment\na.png 0 0 0 0 0 0 1\nb.png 1 2 3\n")
    with pytest.raises(ValueError, match=r"p.txt:3: expected"):
        read_poses(p)
    p.write_text("a.png 0 0 0 0 0 0 1\na.png 0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match="duplicate"):
        read_poses(p)
    p.write_text("a.png 0 0 0 0 0 0 0\n")
    with pytest.raises(ValueError, match=r"p.txt:1: quaternion"):
        read_poses(p)


@pytest.mark.parametrize("fmt", ["cloudvision", "tum", "hloc", "kitti"])
def test_every_format_round_trips(tmp_path, fmt):
    rng = np.random.default_rng(5)
    rows = [(f"{i:06d}.png" if fmt != "tum" else round(1305031102.175304 + i / 30, 6),
             Pose.exp(rng.normal(size=6)))
            for i in range(4)]
    path = write_poses(tmp_path / "p.txt", rows, fmt)
    back = read_poses(path, fmt)
    keys = list(range(4)) if fmt == "kitti" else [n for n, _ in rows]
    assert list(back) == keys
    for k, (_, T) in zip(keys, rows):  # 6 decimals for t; R to 1e-9 (or 10 digits: kitti)
        np.testing.assert_allclose(back[k].matrix(), T.matrix(), atol=2e-6)
        np.testing.assert_allclose(back[k].R, T.R, atol=1e-8)


def test_format_conventions():
    """hloc stores map-to-camera (COLMAP cam_from_world, qw first); tum/kitti camera-to-map."""
    from cloudvision_vps.client.posesfile import format_pose_line

    T_map_cam = Pose.from_quat_xyzw([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], [1.0, 2.0, 3.0])
    tum = format_pose_line(12.5, T_map_cam, "tum").split()
    assert tum[0] == "12.500000" and np.allclose([float(x) for x in tum[1:4]], [1, 2, 3])
    hloc = [float(x) for x in format_pose_line("a.png", T_map_cam, "hloc").split()[1:]]
    T_cam_map = T_map_cam.inverse()
    assert np.allclose(hloc[:4], np.r_[T_cam_map.quat_xyzw()[3], T_cam_map.quat_xyzw()[:3]])
    assert np.allclose(hloc[4:], T_cam_map.t) and np.allclose(hloc[4:], [-2, 1, -3])
    kitti = np.array([float(x) for x in format_pose_line(None, T_map_cam, "kitti").split()])
    assert np.allclose(kitti.reshape(3, 4), T_map_cam.matrix()[:3])
    with pytest.raises(ValueError, match="time stamp"):
        format_pose_line("a.png", T_map_cam, "tum")
    with pytest.raises(ValueError, match="pose format"):
        format_pose_line("a.png", T_map_cam, "colmap")
