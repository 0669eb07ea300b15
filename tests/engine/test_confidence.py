"""The calibrated covariance (lm.pose_covariance) and confidence (verify): what each term of
the model does, the verdict features, the acceptance threshold per request."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.engine import calibration, lm, verify
from cloudvision_vps.server.engine.hypotheses import poses_agree

from synthetic import scored_result


def _with(res: lm.AlignResult, **changes) -> lm.AlignResult:
    d = {k: getattr(res, k) for k in res.__dataclass_fields__}
    d.update(changes)
    return lm.AlignResult(**d)


def test_independent_residuals_give_the_classical_covariance():
    """White residuals, one point per cell: the cluster-robust term is sigma2 H^-1."""
    res = scored_result(Pose.identity(), n=6000, noise=0.02, seed=1)
    cov = lm.pose_covariance(res, cell_px=1e-3, floor_px=0.0)
    classical = res.sigma2 * np.linalg.inv(res.H)
    ratio = np.diag(cov) / np.diag(classical)
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio


def test_repeated_observations_do_not_shrink_the_covariance():
    """Each point observed four times with the same residual (fully correlated neighbours):
    sigma2 H^-1 shrinks four-fold, the clustered covariance does not move."""
    res = scored_result(Pose.identity(), n=800, seed=2)
    rep = _with(res, H=4 * res.H, scores=np.repeat(res.scores, 4, 0),
                score_uv=np.repeat(res.score_uv, 4, 0), score_J=np.repeat(res.score_J, 4, 0))
    a = lm.pose_covariance(res, 32.0, 0.0)
    b = lm.pose_covariance(rep, 32.0, 0.0)
    np.testing.assert_allclose(b, a, rtol=1e-6)
    assert np.all(np.diag(rep.sigma2 * np.linalg.inv(rep.H)) < 0.3 * np.diag(a))


def test_floor_is_the_covariance_of_a_common_pixel_error():
    """floor_px^2 (mean Jbar^T Jbar)^-1: independent of the number of points, quadratic in
    floor_px, and what a whole-view pixel error of that size moves the pose by."""
    res = scored_result(Pose.identity(), n=2000, seed=3)
    base = lm.pose_covariance(res, 32.0, 0.0)
    f1 = lm.pose_covariance(res, 32.0, 0.5) - base
    f2 = lm.pose_covariance(res, 32.0, 1.0) - base
    np.testing.assert_allclose(f2, 4 * f1, rtol=1e-6)
    half = _with(res, scores=res.scores[::2], score_uv=res.score_uv[::2], score_J=res.score_J[::2])
    f_half = lm.pose_covariance(half, 32.0, 1.0) - lm.pose_covariance(half, 32.0, 0.0)
    np.testing.assert_allclose(np.diag(f_half), np.diag(f2), rtol=0.25)
    # Monte Carlo: 1 px of error per cell, the same for the cell's points
    rng = np.random.default_rng(0)
    cell, G = lm._cells(res.score_uv, 32.0)
    J = res.score_J.astype(np.float64)
    Jinv = np.linalg.pinv(J.reshape(-1, 6))
    deltas = []
    for _ in range(3000):
        e = rng.normal(size=(G, 2))[cell]            # (n, 2) px, common within a cell
        deltas.append(Jinv @ e.reshape(-1))
    emp = np.cov(np.array(deltas).T)
    assert np.all(np.diag(emp) <= np.diag(f2) * 1.05)  # the floor bounds the cell-wise error
    assert np.all(np.diag(f2) <= 1e-2)


def _common_parts(res: lm.AlignResult, cell_px: float = 32.0):
    """(sandwich, Ibar^-1, s2) of lm.pose_covariance: s2 = G tr(Ibar S) / 6."""
    sand = lm.pose_covariance(res, cell_px, 0.0)
    ibar_inv = lm.pose_covariance(res, cell_px, 1.0) - sand
    _, G = lm._cells(res.score_uv, cell_px)
    return sand, ibar_inv, G * np.trace(np.linalg.solve(ibar_inv, sand)) / 6


def test_common_term_is_a_share_of_the_cell_variance_the_residuals_show():
    """S + common * s2 Ibar^-1: linear in ``common``; s2 is the pixel variance per cell that
    the sandwich implies (independent cells of 0.4 px: s2 ~ 0.16); it grows with the
    misfit (residuals x3: x9) and not with repeated observations."""
    res = scored_result(Pose.identity(), n=3000, noise=0.4, seed=4)
    sand, ibar_inv, s2 = _common_parts(res, cell_px=1e-3)   # one point per cell
    assert 0.8 * 0.4 ** 2 < s2 < 1.25 * 0.4 ** 2, s2
    c1 = lm.pose_covariance(res, 1e-3, 0.0, 0.2) - sand
    c2 = lm.pose_covariance(res, 1e-3, 0.0, 0.4) - sand
    np.testing.assert_allclose(c2, 2 * c1, rtol=1e-6)
    np.testing.assert_allclose(c1, 0.2 * s2 * ibar_inv, rtol=1e-6, atol=1e-15)
    both = lm.pose_covariance(res, 1e-3, 0.3, 0.2) - sand  # floor and share add up
    np.testing.assert_allclose(both, (0.3 ** 2 + 0.2 * s2) * ibar_inv, rtol=1e-6, atol=1e-15)
    worse = _with(res, scores=3 * res.scores)
    assert _common_parts(worse, 1e-3)[2] == pytest.approx(9 * s2, rel=1e-6)
    res = scored_result(Pose.identity(), n=800, seed=2)
    rep = _with(res, H=4 * res.H, scores=np.repeat(res.scores, 4, 0),
                score_uv=np.repeat(res.score_uv, 4, 0), score_J=np.repeat(res.score_J, 4, 0))
    np.testing.assert_allclose(lm.pose_covariance(rep, 32.0, 0.0, 0.2),
                               lm.pose_covariance(res, 32.0, 0.0, 0.2), rtol=1e-6)


def test_the_confidence_keeps_the_covariance_it_was_fitted_with():
    """The reported covariance is the calibrated model; the confidence's log_sigma_t is that
    of the former constant floor (calibration.CONFIDENCE_COV_FLOOR_PX), so the verdict did
    not move when the model changed."""
    res = [scored_result(Pose.identity(), n=1500, noise=0.3, seed=5)]
    out = verify.Verifier(min_confidence=0.0)([verify.Hypothesis("h", Pose.identity())], res,
                                             [0.6], [60])
    old = lm.pose_covariance(res[0], calibration.COV_CELL_PX, calibration.CONFIDENCE_COV_FLOOR_PX)
    feats = verify.verdict_features([Pose.identity()], [0.6], [60], [0], 0, 0.05, 2.0, old)
    assert out.confidence == verify.confidence(feats)
    new = lm.pose_covariance(res[0], calibration.COV_CELL_PX, 0.0, calibration.COV_COMMON_RATIO)
    np.testing.assert_allclose(out.covariance, verify.covariance_map_cam(new, res[0].T_cam_map))
    assert not np.allclose(new, old)


def test_covariance_refuses_degenerate_results():
    res = scored_result(Pose.identity(), n=50)
    assert lm.pose_covariance(_with(res, status="diverged"), 32.0, 0.1) is None
    assert lm.pose_covariance(_with(res, scores=None), 32.0, 0.1) is None
    assert lm.pose_covariance(_with(res, H=np.zeros((6, 6))), 32.0, 0.1) is None
    assert lm.pose_covariance(_with(res, H=np.full((6, 6), np.nan)), 32.0, 0.1) is None
    assert lm.pose_covariance(_with(res, status="diverged"), 32.0, 0.0, 0.2) is None


# ----------------------------------------------------------------------------- confidence
def test_poses_agree_is_one_rule():
    a = Pose.identity()
    assert poses_agree(a, Pose(np.eye(3), np.array([0.04, 0, 0])), 0.05, 2.0)
    assert not poses_agree(a, Pose(np.eye(3), np.array([0.06, 0, 0])), 0.05, 2.0)
    assert not poses_agree(a, Pose.exp(np.array([0, 0, 0, 0, 0, np.radians(2.5)])), 0.05, 2.0)


def test_verdict_features():
    poses = [Pose(np.eye(3), np.array([x, 0.0, 0.0])) for x in (0.0, 0.01, 1.0)]
    cov = np.diag([1e-6, 2e-6, 1e-6, 1e-8, 1e-8, 1e-8])
    f = verify.verdict_features(poses, [0.8, 0.6, 0.5], [40, 10, 3], [0, 1, 2], 0, 0.05, 2.0, cov)
    assert f["support"] == 0.8 and f["log_inliers"] == pytest.approx(np.log(41))
    assert f["agree"] == 1.0 and f["agreeing"] == 1
    assert f["margin"] == pytest.approx(0.3)           # the rival at 1 m has 0.5
    assert f["log_sigma_t"] == pytest.approx(np.log(2e-3))
    alone = verify.verdict_features(poses[:1], [0.8], [40], [0], 0, 0.05, 2.0)
    assert alone["margin"] == 0.8 and alone["agree"] == 0.0
    assert alone["log_sigma_t"] == 0.0                 # no covariance: as if 1 m


def test_confidence_is_a_probability_that_grows_with_the_evidence():
    base = {"support": 0.5, "log_inliers": np.log1p(30), "margin": 0.5, "agree": 0.0,
            "log_sigma_t": np.log(0.005)}
    p = verify.confidence(base)
    assert 0.0 <= p <= 1.0
    for key, more in (("support", 0.9), ("log_inliers", np.log1p(200)), ("margin", 0.9),
                      ("log_sigma_t", np.log(0.002))):
        assert verify.confidence({**base, key: more}) >= p, key
    assert verify.confidence({**base, "log_sigma_t": 0.0}) < 1e-6  # degenerate: no covariance
    weak = {"support": 0.05, "log_inliers": 0.0, "margin": 0.0, "agree": 0.0,
            "log_sigma_t": np.log(0.005)}
    assert verify.confidence(weak) < calibration.MIN_CONFIDENCE
    # without keypoints (use_sparse_init off) their absence is no evidence against the pose
    dense = {**weak, "support": 0.9, "margin": 0.9}
    assert verify.confidence(dense, keypoints=False) > calibration.MIN_CONFIDENCE
    assert verify.confidence(weak, keypoints=False) < calibration.MIN_CONFIDENCE
    assert verify.confidence({**dense, "margin": 0.05}, keypoints=False) < verify.confidence(
        dense, keypoints=False)  # a close rival at another pose lowers it


def test_min_confidence_trades_recall_for_safety():
    res = [scored_result(Pose.identity())]
    hyp = [verify.Hypothesis("h", Pose.identity())]
    p = verify.Verifier(min_confidence=0.0)(hyp, res, [0.6], [60]).confidence
    assert verify.Verifier(min_confidence=p)(hyp, res, [0.6], [60]).localized
    out = verify.Verifier(min_confidence=min(p + 1e-6, 1.0))(hyp, res, [0.6], [60])
    assert not out.localized and "confidence" in out.message and out.confidence == p
    assert verify.Verifier().min_confidence == calibration.MIN_CONFIDENCE
