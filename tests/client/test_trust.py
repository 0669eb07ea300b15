"""FixGate (client/trust.py): fixes tested against the odometry: aliases refused, start-up and
recovery, the innovation's statistics, invariance to the map frame."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cloudvision_vps.client.trust import NEES_6DOF_999, FixGate, OdometryNoise, _Fix
from cloudvision_vps.geometry import Pose

FIX_COV = np.diag([0.01 ** 2] * 3 + [np.radians(0.3) ** 2] * 3)   # 1 cm, 0.3 deg


def _corridor(n: int) -> list[Pose]:
    """A robot driving along x, 20 cm per step, turning slowly."""
    return [Pose.exp(np.array([0.2 * k, 0.0, 0.0, 0.0, 0.0, 0.02 * k])) for k in range(n)]


def _noisy(T: Pose, cov: np.ndarray, rng) -> Pose:
    """T with a left perturbation drawn from cov."""
    return Pose.exp(rng.multivariate_normal(np.zeros(6), cov)) @ T


class _Result:
    def __init__(self, T, cov=FIX_COV, localized=True):
        self.T_map_cam, self.covariance, self.localized = T, cov, localized


def test_an_alias_between_right_fixes_is_refused():
    rng = np.random.default_rng(0)
    truth = _corridor(12)
    shift = Pose.exp(np.array([1.0, 0, 0, 0, 0, 0]))            # one corridor period
    gate = FixGate()
    reasons = []
    for k, T in enumerate(truth):
        fix = shift @ T if k in (5, 6, 7) else _noisy(T, FIX_COV, rng)
        reasons.append(gate.check(_Result(fix), T).reason)     # odometry = the truth here
    assert reasons[0] == "unconfirmed" and reasons[1] == "confirmed"
    assert reasons[5:8] == ["inconsistent"] * 3
    assert set(reasons[2:5] + reasons[8:]) == {"consistent"}


def test_start_up_waits_for_two_agreeing_fixes():
    truth = _corridor(4)
    shift = Pose.exp(np.array([1.0, 0, 0, 0, 0, 0]))
    gate = FixGate()
    d = [gate.check_pose(shift @ truth[0], FIX_COV, truth[0]),   # an alias first
         gate.check_pose(truth[1], FIX_COV, truth[1]),           # disagrees with it: held
         gate.check_pose(truth[2], FIX_COV, truth[2])]           # agrees with the truth
    assert [x.accepted for x in d] == [False, False, True] and d[2].reason == "confirmed"
    assert gate.anchored and gate.check(_Result(None, localized=False), truth[3]).reason == "no fix"
    assert gate.check_pose(truth[3], FIX_COV, truth[3]).reason == "consistent"


def test_recovery_after_agreeing_rejected_fixes():
    truth = _corridor(9)
    shift = Pose.exp(np.array([1.0, 0, 0, 0, 0, 0]))
    gate = FixGate(switch_after=5)
    assert gate.check_pose(shift @ truth[0], FIX_COV, truth[0]).reason == "unconfirmed"
    assert gate.check_pose(shift @ truth[1], FIX_COV, truth[1]).reason == "confirmed"  # wrong place
    reasons = [gate.check_pose(T, FIX_COV, T).reason for T in truth[2:8]]
    assert reasons == ["inconsistent"] * 4 + ["relocalized", "consistent"]


def test_innovation_is_chi_square_when_the_noise_is_as_stated():
    """Anchor and fix errors drawn from their covariances, odometry noise from the model: the
    innovation's NEES averages 6 and 99.9 % of it is below the threshold."""
    rng = np.random.default_rng(1)
    noise = OdometryNoise()
    gate = FixGate(odometry=noise)
    nees = []
    for _ in range(3000):
        T_a = Pose.exp(rng.normal(0, [3, 3, 1, 0.3, 0.3, 3]))       # anywhere in a map
        D = Pose.exp(rng.normal(0, [0.5, 0.5, 0.1, 0.05, 0.05, 0.5]))  # a motion
        T_b = T_a @ D
        cov_a = np.diag(rng.uniform(0.002, 0.03, 6) ** 2)
        cov_b = np.diag(rng.uniform(0.002, 0.03, 6) ** 2)
        odo_a = Pose.exp(rng.normal(size=6))                        # the odometry's own frame
        D_odo = D @ Pose.exp(rng.multivariate_normal(np.zeros(6), noise.covariance(D)))
        anchor = _Fix(_noisy(T_a, cov_a, rng), cov_a, odo_a)
        fix = _Fix(_noisy(T_b, cov_b, rng), cov_b, odo_a @ D_odo)
        nees.append(gate.innovation(anchor, fix)[0])
    nees = np.array(nees)
    assert 5.5 < nees.mean() < 6.6, nees.mean()
    assert np.mean(nees > NEES_6DOF_999) < 0.005


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=6, max_size=6),
       st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6),
       st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6))
def test_the_test_does_not_depend_on_the_map_frame(frame, motion, error):
    """Moving every map pose by a rigid G (covariances by its adjoint) leaves the NEES."""
    G = Pose.exp(np.array(frame))
    T_a = Pose.exp(np.array([1.0, 2.0, 0.5, 0.1, 0.0, 0.3]))
    D = Pose.exp(np.array(motion))
    fix_T = Pose.exp(np.array(error)) @ T_a @ D
    odo = Pose.exp(np.array([0.3, -1.0, 0.0, 0.0, 0.2, 0.0]))
    gate = FixGate()
    a, b = _Fix(T_a, FIX_COV, odo), _Fix(fix_T, 2 * FIX_COV, odo @ D)
    Ad = G.adjoint()
    a2 = _Fix(G @ T_a, Ad @ FIX_COV @ Ad.T, odo)
    b2 = _Fix(G @ fix_T, Ad @ (2 * FIX_COV) @ Ad.T, odo @ D)
    n1, n2 = gate.innovation(a, b)[0], gate.innovation(a2, b2)[0]
    assert n2 == pytest.approx(n1, rel=1e-6, abs=1e-6)


def test_bad_input_names_the_problem():
    gate = FixGate()
    with pytest.raises(ValueError, match="covariance"):
        gate.check_pose(Pose.identity(), np.eye(3), Pose.identity())
    with pytest.raises(ValueError, match="covariance"):
        gate.check_pose(Pose.identity(), np.full((6, 6), np.nan), Pose.identity())
    with pytest.raises(ValueError, match="Pose"):
        gate.check_pose(np.eye(4), FIX_COV, Pose.identity())
    with pytest.raises(ValueError, match="t_per_m"):
        OdometryNoise(t_per_m=-1)
    with pytest.raises(ValueError, match="floors"):
        OdometryNoise(t_floor_m=0)
    with pytest.raises(ValueError, match="max_nees"):
        FixGate(max_nees=float("nan"))
    assert not gate.anchored  # nothing was taken in


class _Ambiguous(_Result):
    def __init__(self, T, alternative):
        super().__init__(T)
        self.T_map_cam_alternative = alternative


def test_an_ambiguous_fix_is_resolved_by_the_odometry():
    """Two places as well supported (the server's T_map_cam_alternative): the one the
    odometry agrees with is accepted, whichever the server ranked first; neither, or no
    anchor yet: held."""
    truth = _corridor(6)
    shift = Pose.exp(np.array([1.0, 0, 0, 0, 0, 0]))
    gate = FixGate()
    assert gate.check(_Ambiguous(shift @ truth[0], truth[0]), truth[0]).reason == "ambiguous"
    assert not gate.anchored
    for k in (0, 1):
        gate.check_pose(truth[k], FIX_COV, truth[k])
    assert gate.anchored
    d = gate.check(_Ambiguous(shift @ truth[2], truth[2]), truth[2])   # the alias ranked first
    assert d.accepted and d.reason == "alternative"
    np.testing.assert_allclose(d.T_map_cam.matrix(), truth[2].matrix())
    d = gate.check(_Ambiguous(truth[3], shift @ truth[3]), truth[3])
    assert d.accepted and d.reason == "consistent"
    np.testing.assert_allclose(d.T_map_cam.matrix(), truth[3].matrix())
    far = Pose.exp(np.array([5.0, 0, 0, 0, 0, 0]))
    d = gate.check(_Ambiguous(shift @ truth[4], far @ truth[4]), truth[4])
    assert not d.accepted and d.reason == "ambiguous" and d.T_map_cam is None
    assert gate.check(_Result(truth[5]), truth[5]).T_map_cam is not None
