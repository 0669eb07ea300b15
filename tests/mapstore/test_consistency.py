"""The map's pose noise (mapstore/build/consistency.py): exact poses give almost none, a
database frame placed off its true pose is found off by that much."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose, so3_exp, so3_log
from cloudvision_vps.mapstore.build import BuildOptions, build_map
from cloudvision_vps.mapstore.build.consistency import pose_consistency
from cloudvision_vps.mapstore.readers import DepthFrame, Frame, Recording

from synth import Room, texture_png, trajectory

CAM = Camera.pinhole(320, 240, 120.0, 120.0, 159.5, 119.5)  # wide: floor, walls and the box


@pytest.fixture(scope="module")
def recording():
    room = Room()
    T = trajectory(14, step=0.08)
    frames = []
    for i, T_wc in enumerate(T):
        d = room.depth(CAM, T_wc)
        frames.append(Frame(name=f"f{i:02d}", camera=CAM, load_image=lambda i=i: texture_png(i),
                            T_world_cam=T_wc, depth=DepthFrame(load=lambda d=d: d, camera=CAM)))
    return Recording(frames=frames, source="synthetic", format="test"), T


def test_exact_poses_have_almost_no_pose_noise(recording):
    rec, T = recording
    out = pose_consistency(rec, T, None, [3, 7, 10], 0.02)
    assert out["frames"] == 3 and out["skipped"] == 0
    assert out["rms_t_m"] < 2e-3 and out["rms_r_deg"] < 0.1
    C = np.asarray(out["covariance"])
    assert C.shape == (6, 6) and np.allclose(C, C.T) and np.linalg.eigvalsh(C).min() > -1e-15


def test_a_frame_off_its_pose_is_found_off_by_that_much(recording):
    rec, T = recording
    off = Pose(so3_exp(np.radians([0.0, 1.0, 0.0])), [0.0, 0.0, 0.0]) @ T[7]
    off = Pose(off.R, off.t + np.array([0.02, -0.01, 0.0]))
    given = list(T)
    given[7] = off
    out = pose_consistency(rec, given, None, [7], 0.02)
    x = np.asarray(out["corrections"]["f07"])
    # the correction moves the given camera back to the true one
    assert np.linalg.norm(given[7].t + x[:3] - T[7].t) < 3e-3
    assert np.degrees(np.linalg.norm(so3_log(so3_exp(x[3:]) @ given[7].R @ T[7].R.T))) < 0.1
    assert out["rms_t_m"] > 0.015 and out["rms_r_deg"] > 0.7


def test_build_map_records_the_pose_noise_unless_told_not_to(recording):
    rec, _ = recording
    m = build_map(rec, BuildOptions(every=3, calibration="off"))
    pc = m.metadata["pose_consistency"]
    assert pc["frames"] + pc["skipped"] == 5 and pc["frames"] >= 3
    assert np.asarray(pc["covariance"]).shape == (6, 6)
    assert "pose_check_s" in m.metadata["timings"]
    m = build_map(rec, BuildOptions(every=3, calibration="off", pose_check=False))
    assert "pose_consistency" not in m.metadata


def test_no_range_data_no_pose_noise(recording):
    rec, T = recording
    images = Recording(frames=[Frame(f.name, f.camera, f.load_image, f.T_world_cam)
                               for f in rec.frames], source="x", format="test")
    assert pose_consistency(images, T, None, [3], 0.02) is None
