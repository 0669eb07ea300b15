"""Calibration refinement on the synthetic world with a perturbed extrinsic and focal length.

Half resolution keeps this test fast; at full resolution (640 x 480, 20 frames) the same
perturbation is recovered to 1.6 mm / 0.026 deg / 0.09 % (see the report)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose, so3_exp
from cloudvision_vps.mapstore.build import BuildOptions, build_map
from cloudvision_vps.mapstore.build.calibration import refine_calibration
from cloudvision_vps.mapstore.readers import read_recording


@pytest.fixture(scope="module")
def world_map(tmp_path_factory):
    gen = pytest.importorskip("cloudvision_vps.world")
    out = tmp_path_factory.mktemp("calib") / "w"
    gen.generate_world("small", out, seed=0, image_scale=0.5, scout_frames=16, robot_frames=2)
    return build_map(read_recording(out / "scout", "kitti"), BuildOptions(every=2))


def test_recovers_perturbed_extrinsic_and_focal(world_map):
    m = world_map
    truth = [im.T_map_cam for im in m.images]
    cam = m.images[0].camera
    axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    t = np.array([0.02, -0.015, 0.016])
    E = Pose(so3_exp(np.radians(1.0) * axis), 0.03 * t / np.linalg.norm(t))  # 1 deg, 3 cm
    bad = Camera.pinhole(cam.width, cam.height, 1.03 * cam.fx, 1.03 * cam.fy, *cam.c)  # 3 %
    m.images = [replace(im, camera=bad, T_map_cam=im.T_map_cam @ E) for im in m.images]
    rep = refine_calibration(m)
    assert rep["rmse_after_px"] < 0.25 * rep["rmse_before_px"] and rep["rmse_after_px"] < 1.0
    for im, T in zip(m.images, truth):
        dt, dr = im.T_map_cam.distance(T)
        assert dt < 0.01 and dr < 0.2
    assert abs(m.images[0].camera.fx / cam.fx - 1) < 0.006
    assert abs(m.images[0].camera.fy / cam.fy - 1) < 0.006
    assert m.metadata["calibration_refinement"]["num_residuals"] > 200


def test_needs_two_images(world_map):
    one = replace(world_map, images=world_map.images[:1])
    with pytest.raises(ValueError, match="at least two database images"):
        refine_calibration(one)
