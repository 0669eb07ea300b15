"""The verdict's pose-level ratio test (``verify.ambiguous_rival``): two places ranked alike
are not localized, whatever each one's confidence; rivals at the same place, or ranked clearly
lower, change nothing."""
from __future__ import annotations

import numpy as np

from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.engine import verify

from synthetic import scored_result

ONE_METRE = Pose.from_Rt(np.eye(3), [1.0, 0.0, 0.0])   # a corridor one period along
TWO_CM = Pose.from_Rt(np.eye(3), [0.02, 0.0, 0.0])     # the same place


def _verdict(poses: list[Pose], supports: list[float], inliers: list[int],
             min_confidence: float = 0.6) -> verify.Verdict:
    hyp = [verify.Hypothesis(f"pnp:{k}", T) for k, T in enumerate(poses)]
    res = [scored_result(T, seed=k) for k, T in enumerate(poses)]
    return verify.Verifier(min_confidence=min_confidence)(hyp, res, supports, inliers)


def test_a_rival_place_as_well_supported_is_ambiguous():
    out = _verdict([Pose.identity(), ONE_METRE], [0.80, 0.79], [100, 90])
    assert not out.localized and out.message.startswith("ambiguous")
    assert "1.00 m" in out.message and out.best == 0
    assert out.confidence == verify.AMBIGUOUS_CONFIDENCE  # capped: each alone scores ~1
    assert out.T_map_cam is None and out.covariance is None
    # a client that can tell the places apart (its own filter) asks for it: the chosen pose
    anyway = _verdict([Pose.identity(), ONE_METRE], [0.80, 0.79], [100, 90], min_confidence=0.5)
    assert anyway.localized and anyway.message.startswith("ambiguous")
    np.testing.assert_allclose(anyway.T_map_cam.matrix(), np.eye(4), atol=1e-12)
    # ... with the other place's pose, for that filter (scored_result's poses are T_cam_map)
    np.testing.assert_allclose(anyway.T_map_cam_rival.matrix(), ONE_METRE.inverse().matrix())
    assert _verdict([Pose.identity()], [0.80], [100]).T_map_cam_rival is None


def test_a_clearly_lower_rival_or_one_at_the_same_place_changes_nothing():
    alone = _verdict([Pose.identity()], [0.80], [100])
    lower = _verdict([Pose.identity(), ONE_METRE], [0.80, 0.70], [100, 90])
    near = _verdict([Pose.identity(), TWO_CM], [0.80, 0.80], [100, 100])
    for out in (lower, near):
        assert out.localized and out.best == 0
        np.testing.assert_allclose(out.T_map_cam.matrix(), alone.T_map_cam.matrix())


def test_below_min_support_the_keypoint_inliers_are_compared():
    """The keypoint regime (every support below MIN_SUPPORT): choose ranks by inliers, so
    the test does too; a far rival with more support but far fewer inliers is no tie."""
    tie = _verdict([Pose.identity(), ONE_METRE], [0.10, 0.12], [100, 97])
    assert not tie.localized and tie.message.startswith("ambiguous")
    clear = _verdict([Pose.identity(), ONE_METRE], [0.10, 0.12], [100, 60])
    assert clear.localized and clear.best == 0


def test_rival_is_chosen_among_the_far_candidates_only():
    poses = [Pose.identity(), TWO_CM, ONE_METRE]
    T = [p.inverse() for p in poses]
    ok = [0, 1, 2]
    assert verify.ambiguous_rival(T, [0.8, 0.8, 0.5], [100] * 3, ok, 0, True) is None
    assert verify.ambiguous_rival(T, [0.8, 0.8, 0.79], [100] * 3, ok, 0, True) == 2
    assert verify.ambiguous_rival(T, [0.8, 0.8, 0.79], [100] * 3, [0, 1], 0, True) is None


def test_without_keypoints_the_support_is_compared():
    """``use_sparse_init`` off (no inliers at all): the dense supports decide, never a tie
    of zero inliers."""
    hyp = [verify.Hypothesis(f"h{k}", T) for k, T in enumerate([Pose.identity(), ONE_METRE])]
    res = [scored_result(T, seed=k) for k, T in enumerate([Pose.identity(), ONE_METRE])]
    v = verify.Verifier(min_confidence=0.0)
    clear = v(hyp, res, [0.6, 0.2], None)
    assert clear.localized and "ambiguous" not in clear.message
    tie = v(hyp, res, [0.6, 0.595], None)
    assert tie.message.startswith("ambiguous") and tie.confidence <= verify.AMBIGUOUS_CONFIDENCE
