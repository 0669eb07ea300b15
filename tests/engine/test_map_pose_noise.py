"""The map's pose noise in a result's covariance (verify.with_map_pose_noise) and its
validation at ingest (ingest.pose_noise)."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Pose, so3_exp
from cloudvision_vps.server.engine import ingest, verify


def test_centre_and_rotation_noise_becomes_the_left_perturbation_of_T_map_cam():
    rng = np.random.default_rng(0)
    T_map_cam = Pose(so3_exp(rng.normal(size=3)), rng.normal(size=3) * 3)
    J = np.eye(6)
    for k in range(6):  # each (dc, dphi) direction, small: delta = log(T_true T^-1) = J x
        x = np.zeros(6)
        x[k] = 1e-6
        T_true = Pose(so3_exp(x[3:]) @ T_map_cam.R, T_map_cam.t + x[:3])
        J[:, k] = (T_true @ T_map_cam.inverse()).log() / 1e-6
    A = rng.normal(size=(6, 6))
    noise = A @ A.T * 1e-4
    base = np.diag([1e-6] * 3 + [1e-7] * 3)
    out = verify.with_map_pose_noise(base, noise.tolist(), T_map_cam)
    assert np.allclose(out, base + J @ noise @ J.T, rtol=1e-4, atol=1e-12)
    assert verify.with_map_pose_noise(base, None, T_map_cam) is base
    assert verify.with_map_pose_noise(None, noise, T_map_cam) is None


def test_pose_noise_of_a_map_is_read_and_a_malformed_one_named():
    C = np.diag([1e-4] * 3 + [1e-5] * 3)
    assert np.allclose(ingest.pose_noise({"pose_consistency": {"covariance": C.tolist()}}), C)
    assert ingest.pose_noise({}) is None and ingest.pose_noise(None) is None
    for bad in ([[1.0]], (-C).tolist(), [[float("nan")] * 6] * 6, "x", None):
        with pytest.raises(ValueError, match="pose_consistency.covariance"):
            ingest.pose_noise({"pose_consistency": {"covariance": bad}})
    with pytest.raises(ValueError, match="pose_consistency.covariance"):
        ingest.pose_noise({"pose_consistency": {}})
