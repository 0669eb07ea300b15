"""The one PnP implementation (server.engine.pnp): PoseLib and OpenCV on the same matches,
distorted cameras as observed, outliers, determinism, and the input checks."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose, so3_exp
from cloudvision_vps.server.engine.pnp import PNP_METHODS, PnPOptions, camera_dict, solve_pnp

PINHOLE = Camera.pinhole(640, 480, 520.0, 518.0, 318.6, 255.3)
# TUM freiburg1's published colour calibration: strong radial distortion
FULL_OPENCV = Camera("FULL_OPENCV", 640, 480, [517.306408, 516.469215, 318.643040, 255.313989,
                                               0.262383, -0.953104, -0.005358, 0.002628, 1.163314, 0, 0, 0])
FISHEYE = Camera("OPENCV_FISHEYE", 640, 480, [300.0, 300.0, 320.0, 240.0, 0.05, -0.01, 0.002, 0.0])


def _problem(camera: Camera, n=200, outliers=0.3, noise_px=0.5, seed=1):
    """Map points in front of a camera at a known pose, observed pixels with noise and a
    fraction of wrong matches -> (xyz, uv, T_cam_map, outlier mask)."""
    rng = np.random.default_rng(seed)
    T_cam_map = Pose(so3_exp([0.1, -0.3, 0.05]), np.array([0.2, -0.1, 0.5]))
    uv_true = rng.uniform([20, 20], [camera.width - 20, camera.height - 20], (n, 2))
    z = rng.uniform(1.0, 5.0, n)
    xyz = T_cam_map.inverse().transform(camera.unproject(uv_true) * z[:, None])
    uv = uv_true + rng.normal(0, noise_px, (n, 2))
    bad = rng.random(n) < outliers
    uv[bad] = rng.uniform([0, 0], [camera.width, camera.height], (int(bad.sum()), 2))
    return xyz, uv, T_cam_map, bad


@pytest.mark.parametrize("camera", [PINHOLE, FULL_OPENCV, FISHEYE], ids=["pinhole", "full_opencv", "fisheye"])
@pytest.mark.parametrize("method", ["poselib", "magsac"])
def test_recovers_the_pose_through_outliers_and_distortion(camera, method):
    xyz, uv, T, bad = _problem(camera)
    sol, msg = solve_pnp(xyz, uv, camera, PnPOptions(method=method, max_iterations=2000))
    assert sol is not None, msg
    dt, dr = sol.T_cam_map.inverse().distance(T.inverse())
    assert dt < 0.01 and dr < 0.2, (dt, dr)
    assert sol.num_matches == len(xyz)
    # the inliers are the right matches (a wrong one may land within 4 px by chance)
    assert sol.inliers[~bad].mean() > 0.97 and sol.inliers[bad].mean() < 0.05


def test_poselib_refines_better_than_a_minimal_sample():
    """PoseLib polishes on all inliers: with 0.5 px noise the pose is within a few mm."""
    xyz, uv, T, _ = _problem(FULL_OPENCV, n=400, outliers=0.2)
    sol, _ = solve_pnp(xyz, uv, FULL_OPENCV)
    dt, dr = sol.T_cam_map.inverse().distance(T.inverse())
    assert dt < 3e-3 and dr < 0.05, (dt, dr)


@pytest.mark.parametrize("method", PNP_METHODS)
def test_deterministic_for_a_seed(method):
    xyz, uv, _, _ = _problem(PINHOLE, outliers=0.5)
    o = PnPOptions(method=method, max_iterations=300)
    a, _ = solve_pnp(xyz, uv, PINHOLE, o)
    b, _ = solve_pnp(xyz, uv, PINHOLE, o)
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.T_cam_map.R, b.T_cam_map.R)
    np.testing.assert_array_equal(a.T_cam_map.t, b.T_cam_map.t)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_no_pose_with_too_few_matches_or_inliers():
    xyz, uv, _, _ = _problem(PINHOLE, n=40, outliers=0.0)
    sol, msg = solve_pnp(xyz[:11], uv[:11], PINHOLE, PnPOptions(min_inliers=12))
    assert sol is None and "only 11" in msg
    rng = np.random.default_rng(0)  # pure noise: no pose gathers 12 inliers
    junk = rng.uniform([0, 0], [640, 480], (40, 2))
    for method in ("poselib", "magsac"):
        sol, msg = solve_pnp(xyz, junk[:40], PINHOLE,
                             PnPOptions(method=method, min_inliers=30, threshold_px=1.0))
        assert sol is None and msg


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="unknown PnP method"):
        PnPOptions(method="epnp")
    with pytest.raises(ValueError, match="threshold_px"):
        PnPOptions(threshold_px=0)
    with pytest.raises(ValueError, match="one pixel per point"):
        solve_pnp(np.zeros((20, 3)), np.zeros((19, 2)), PINHOLE)
    assert camera_dict(FULL_OPENCV)["model"] == "FULL_OPENCV" and len(camera_dict(FULL_OPENCV)["params"]) == 12


def test_engine_and_baseline_share_the_solver():
    from cloudvision_vps.evaluation.baselines.sift_pnp import SiftPnPConfig, solve_pnp as sift_pnp
    from cloudvision_vps.server.engine.init import SparseInitializer

    xyz, uv, T, _ = _problem(FULL_OPENCV)
    init = SparseInitializer("sift", pnp_method="poselib")
    res = init.pnp(xyz, uv, FULL_OPENCV)
    T_map_cam, mask, msg = sift_pnp(xyz, uv, FULL_OPENCV, SiftPnPConfig(ransac_iters=1000,
                                                                          ransac_confidence=0.999))
    assert res is not None and T_map_cam is not None, msg
    # the same solver and options (the engine's max 1000 iterations, 99.9 %): the same pose
    assert res.T_cam_map.inverse().distance(T_map_cam)[0] < 1e-9
    assert res.num_inliers == int(mask.sum())
    with pytest.raises(ValueError, match="unknown pnp_method"):
        SparseInitializer("sift", pnp_method="epnp")
