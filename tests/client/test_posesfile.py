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
