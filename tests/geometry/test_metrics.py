import numpy as np
import pytest

from cloudvision_vps.geometry import Pose, pose_errors, recall_table, so3_exp


def test_pose_errors_and_failure_is_infinite():
    T = Pose(so3_exp(np.array([0.1, 0.2, 0.3])), np.array([1.0, 2.0, 3.0]))
    est = Pose.exp(np.array([0.01, 0, 0, 0, 0, np.radians(1.0)])) @ T
    dt, dr = pose_errors(est, T)
    assert dr == pytest.approx(1.0, abs=1e-9)
    assert dt == pytest.approx(np.linalg.norm(est.t - T.t))
    assert pose_errors(None, T) == (float("inf"), float("inf"))


def test_drifted_ground_truth_is_projected():
    T = Pose(so3_exp(np.array([0.1, 0.2, 0.3])), np.zeros(3))
    drifted = Pose.__new__(Pose)
    object.__setattr__(drifted, "R", T.R * 0.9995)
    object.__setattr__(drifted, "t", T.t)
    assert pose_errors(T, drifted)[1] < 1e-6


def test_recall_table_counts_failures():
    et = [0.005, 0.03, 0.2, float("inf")]
    er = [0.05, 1.0, 1.0, float("inf")]
    tab = recall_table(et, er)
    assert tab["n"] == 4
    assert tab["recall"]["1cm_1deg"] == 0.25
    assert tab["recall"]["5cm_2deg"] == 0.5
    assert tab["recall"]["25cm_2deg"] == 0.75
    assert tab["median_t_m"] == pytest.approx((0.03 + 0.2) / 2)
