"""Maps from the real data in /work/shared/data (skipped when it is absent)."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.mapstore.build import BuildOptions, build_map
from cloudvision_vps.mapstore.readers import read_recording

pytestmark = pytest.mark.shared


def test_7scenes_map_from_all_depth_frames(shared_data):
    root = shared_data / "7scenes-redkitchen-50"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    rec = read_recording(root, "7scenes")
    assert len(rec) == 50 and rec.frames[0].depth.camera.fx == 585 and rec.frames[0].camera.fx == 525
    opt = BuildOptions(every=10, depth_stride=2, pose_check=False)  # (tests/mapstore/test_consistency.py)
    m = build_map(rec, opt)
    assert [im.name for im in m.images] == [f"frame-{i:06d}.color.png" for i in range(150, 200, 10)]
    assert m.metadata["build"]["num_frames"] == 50
    # the kitchen lies 0.9 - 3.1 m in front of the cameras
    for i, im in enumerate(m.images):
        z = im.T_map_cam.inverse().transform(m.points[m.covisible(i)])[:, 2]
        assert len(z) > 5000 and 0.8 < np.median(z) < 3.2
    # depth of frame 150 re-projected into frame 190 agrees with frame 190's own depth
    f0, f1 = rec.frames[0], rec.frames[40]
    from cloudvision_vps.mapstore.build.depth import depth_to_points

    p, _ = depth_to_points(f0.depth.load(), f0.depth.camera)
    pc = (f1.T_world_cam.inverse() @ f0.T_world_cam).transform(p)
    uv, ok = f1.depth.camera.project(pc)
    d1 = f1.depth.load()
    u, v = np.round(uv[ok]).astype(int).T
    u, v = np.clip(u, 0, 639), np.clip(v, 0, 479)
    valid = d1[v, u] > 0
    assert np.median(np.abs(d1[v, u][valid] - pc[ok, 2][valid])) < 0.03


def test_dgp_lidar_projects_onto_the_image(shared_data):
    root = shared_data / "dgp-lidar-camera"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    rec = read_recording(root, "kitti")
    assert len(rec) == 3 and rec.frames[0].camera.width == 1936
    # scans are placed at their own time (poses_lidar_time.txt), 9 ms after the image
    f = rec.frames[1]
    assert f.lidar.timestamp - f.timestamp == pytest.approx(0.00819, abs=2e-4)
    m = build_map(rec, BuildOptions())
    assert m.num_images == 3 and np.all(np.diff(m.covis_indptr) > 5000)
    # points seen by image 0 lie 5-180 m ahead, road below the camera (y down in camera 0)
    pc = m.images[0].T_map_cam.inverse().transform(m.points[m.covisible(0)])
    assert 5 < np.median(pc[:, 2]) < 60 and np.percentile(pc[:, 1], 90) > 1.0
