"""Hypotheses and verdict: pick the best alignment, its covariance and a confidence, or say
``not_localized`` rather than return a wrong pose.

Each hypothesis is aligned on the points of the references nearest to it. ``choose`` picks
the result to report: while some result has dense *support* >= ``MIN_SUPPORT`` (the fraction
of the selected points that project into the query with a squared feature residual below
``INLIER_THRESHOLD`` at the finest level), the highest support wins (ties: lowest cost); the
dense features decide there, and they tell an aliased place (a corridor one period off, whose
keypoints match as well) from the right one. Below it, the dense evidence is too weak to rank
poses (motion-blurred real images: the right poses of tum-fr1-rpy have support 0.05-0.2, their
rivals as much), and the result with the most *keypoint inliers* wins (ties: support). Support,
not the robust cost, ranks because the cost is weighted by the query's confidence, which a wrong
pose can lower by looking at textureless parts of the image. The
covariance is ``sigma2 * inv(H)`` of the Gauss-Newton Hessian (residual variance scaled),
moved from the solver's left perturbation of ``T_cam_map`` to the left perturbation of
``T_map_cam``: with ``T_cam_map <- exp(d) T_cam_map``, ``T_map_cam <- exp(-Ad(T_map_cam) d)
T_map_cam``. Confidence grows with support and with the agreement of other hypotheses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Pose, skew

from . import calibration, lm
from .hypotheses import poses_agree


@dataclass(frozen=True)
class Hypothesis:
    """An initial ``T_cam_map`` and where it came from ("prior", "pnp:<ref>:<inliers>",
    "reference:<name>"); ``all_levels``: align over every level (a rough start) rather than
    only the finest ones (a PnP start is already inside their basin)."""

    source: str
    T_cam_map: Pose
    all_levels: bool = False


@dataclass(frozen=True)
class Verdict:
    localized: bool
    best: int | None           # index into the hypotheses (None: none succeeded)
    T_map_cam: Pose | None
    covariance: np.ndarray | None
    confidence: float
    support: float
    message: str
    features: dict | None = None   # verdict_features of ``best`` (None: nothing aligned)
    T_map_cam_rival: Pose | None = None   # the other place of an ambiguous verdict (``ambiguous_rival``)


def support_fraction(points: np.ndarray, level: lm.Level, T_cam_map: Pose, opts: lm.LMOptions,
                     threshold: float) -> float:
    """Fraction of ``points`` (N, 3) with a valid projection and |r|^2 < ``threshold``."""
    if len(points) == 0:
        return 0.0
    ev = lm.evaluate(points, level, T_cam_map, opts)
    return float(np.mean(ev.valid & (ev.sq_norms < threshold)))


def covariance_map_cam(cov_cam: np.ndarray | None, T_cam_map: Pose) -> np.ndarray | None:
    """(6, 6) covariance of the solver's left perturbation of ``T_cam_map`` -> that of the
    left perturbation of T_map_cam over (x, y, z, rx, ry, rz) (None stays None)."""
    if cov_cam is None:
        return None
    A = T_cam_map.inverse().adjoint()
    cov = A @ np.asarray(cov_cam, np.float64) @ A.T
    return 0.5 * (cov + cov.T)


def centre_to_left(T_map_cam: Pose) -> np.ndarray:
    """(6, 6) J with ``delta = J x``: ``x`` = (camera-centre shift, rotation vector), map axes,
    -> the left perturbation ``delta`` of ``T_map_cam`` (``T_true = exp(delta) T_map_cam``:
    the centre moves by ``rho + phi x c``, so ``rho = dc + [c]x dphi``)."""
    J = np.eye(6)
    J[:3, 3:] = skew(T_map_cam.t)
    return J


def with_map_pose_noise(cov: np.ndarray | None, pose_noise, T_map_cam: Pose) -> np.ndarray | None:
    """``cov`` (left perturbation of ``T_map_cam``, map axes) plus the map's pose noise
    (``PreparedMap.info["pose_noise"]``: camera centre and rotation, map axes; None: nothing
    to add), moved by ``centre_to_left``. A pose localized against database frames inherits
    their pose errors, which no residual of the query shows (engine README, "Covariance")."""
    if cov is None or pose_noise is None:
        return cov
    J = centre_to_left(T_map_cam)
    out = np.asarray(cov, np.float64) + J @ np.asarray(pose_noise, np.float64) @ J.T
    return 0.5 * (out + out.T)


def pose_covariance_cam(result: lm.AlignResult) -> np.ndarray | None:
    """The calibrated covariance of an aligned pose in the solver's frame (left perturbation
    of T_cam_map: the camera centre's motion in camera axes first), or None when the
    geometry is degenerate."""
    return lm.pose_covariance(result, calibration.COV_CELL_PX, 0.0, calibration.COV_COMMON_RATIO)


def confidence_covariance_cam(result: lm.AlignResult) -> np.ndarray | None:
    """The covariance the confidence's ``log_sigma_t`` was fitted with (the former constant
    floor, ``calibration.CONFIDENCE_COV_FLOOR_PX``); None exactly when
    ``pose_covariance_cam`` is."""
    return lm.pose_covariance(result, calibration.COV_CELL_PX, calibration.CONFIDENCE_COV_FLOOR_PX)


def candidates(results: list[lm.AlignResult], sparse: list[int], sparse_fraction: float,
               sparse_min_inliers: int) -> list[int]:
    """Indices of the successful results the keypoints do not contradict: with at least
    ``sparse_min_inliers`` inliers somewhere, those with fewer than ``sparse_fraction`` x
    the most are out."""
    ok = [i for i, r in enumerate(results) if r.success]
    most = max((sparse[i] for i in ok), default=0)
    if most >= sparse_min_inliers:
        ok = [i for i in ok if sparse[i] >= sparse_fraction * most]
    return ok


def choose(results: list[lm.AlignResult], supports: list[float], sparse: list[int],
           ok: list[int], min_support: float) -> int:
    """The result to report among the candidates ``ok`` (module doc): the highest support
    while one reaches ``min_support``, else the most keypoint inliers (``sparse``)."""
    if max(supports[i] for i in ok) >= min_support:
        return max(ok, key=lambda i: (supports[i], -results[i].cost))
    return max(ok, key=lambda i: (sparse[i], supports[i], -results[i].cost))


def ambiguous_rival(T_map_cam: list[Pose], supports: list[float], sparse: list[int],
                    ok: list[int], best: int, dense: bool) -> int | None:
    """A pose-level ratio test (Lowe's, one level up): the candidate among ``ok`` at
    another place (``CORRECT_M`` or ``CORRECT_DEG`` or more from the chosen ``best``, so
    that one of the two is wrong) that ranks as high as it, on what ``choose`` ranked by:
    support >= ``AMBIGUOUS_SUPPORT`` x the chosen one's when ``dense`` (the dense regime),
    else keypoint inliers >= ``AMBIGUOUS_INLIERS`` x its. None when no candidate does."""
    far = [i for i in ok if i != best and not poses_agree(
        T_map_cam[i], T_map_cam[best], calibration.CORRECT_M, calibration.CORRECT_DEG)]
    if dense:
        close = [i for i in far if supports[i] >= AMBIGUOUS_SUPPORT * supports[best]]
        return max(close, key=lambda i: supports[i], default=None)
    close = [i for i in far if sparse[i] >= AMBIGUOUS_INLIERS * sparse[best]]
    return max(close, key=lambda i: sparse[i], default=None)


def verdict_features(T_map_cam: list[Pose], supports: list[float], sparse: list[int],
                     ok: list[int], best: int, agree_m: float, agree_deg: float,
                     cov_cam: np.ndarray | None = None) -> dict:
    """What the confidence is a function of, for the chosen result ``best`` among the
    candidates ``ok``: its ``support``, its keypoint inliers (``log_inliers`` = log(1 + n)),
    ``margin`` (its support minus the best support of a candidate at another pose: an
    aliased place has a close runner-up), ``log_sigma_t`` (log of the RMS camera-centre
    sigma in metres of its covariance ``cov_cam`` (solver frame): a wrong pose is held
    loosely by points that do not fit; 0, i.e. 1 m, without one) and ``agree`` (1 when
    another candidate reached the same pose), plus ``agreeing`` (their count)."""
    others = [i for i in ok if i != best]
    same = [i for i in others if poses_agree(T_map_cam[i], T_map_cam[best], agree_m, agree_deg)]
    rival = max((supports[i] for i in others if i not in same), default=0.0)
    return {"support": float(supports[best]), "log_inliers": float(np.log1p(sparse[best])),
            "margin": float(supports[best] - rival), "agree": float(bool(same)),
            "agreeing": len(same), "log_sigma_t": float(
                0.5 * np.log(max(np.trace(cov_cam[:3, :3]), 1e-12)) if cov_cam is not None else 0.0)}


def confidence(features: dict, keypoints: bool = True) -> float:
    """P(pose within (CORRECT_M, CORRECT_DEG)) of the logistic model in ``calibration``;
    ``keypoints`` False (the engine ran without them): the model of the dense evidence
    alone, fitted on the same samples (no keypoint inliers is then no evidence against)."""
    bias, weights = ((calibration.CONFIDENCE_BIAS, calibration.CONFIDENCE_WEIGHTS) if keypoints
                     else (calibration.DENSE_CONFIDENCE_BIAS, calibration.DENSE_CONFIDENCE_WEIGHTS))
    z = bias + sum(w * features[k] for k, w in weights.items())
    return float(1.0 / (1.0 + np.exp(-np.clip(z, -50.0, 50.0))))


# The verdict's thresholds (constants: no user would choose them; the per-request safety
# knob is ``min_confidence``, the calibrated probability that the pose is right)
INLIER_THRESHOLD = 0.5   # squared feature residual norm (finest level) that counts as support
MIN_SUPPORT = 0.3        # support that accepts a pose on the dense evidence alone (and ranks by it)
SPARSE_FRACTION = 0.3    # results with fewer keypoint inliers than this x the most are out ...
SPARSE_MIN_INLIERS = 8   # ... when the most is at least this
SPARSE_ACCEPT = 20       # keypoint inliers that accept a pose below MIN_SUPPORT ...
SPARSE_MIN_SUPPORT = 0.2  # ... if its support is at least this (wide baselines)
#: Strong keypoint evidence, weak dense evidence: a pose with support below SPARSE_MIN_SUPPORT
#: is still accepted with at least STRONG_KEYPOINTS x SPARSE_ACCEPT keypoint inliers and support
#: >= WEAK_SUPPORT. The right poses of motion-blurred real images (tum-fr1-rpy) have support
#: 0.05-0.2 and 60-300 inliers; the aliased poses of the synthetic moving office that reach
#: support 0.1-0.16 have 40-51 (bench/README.md, "Verdict on real images")
STRONG_KEYPOINTS = 3
WEAK_SUPPORT = 0.05
#: Ambiguity (``ambiguous_rival``): a pose at another place ranked within these shares of the
#: chosen one is a coin flip, whatever the confidence model says of each alone. On the
#: synthetic office's corridor (a texture that repeats every metre) the wrong poses that passed
#: min_confidence had a rival at 0.989-0.996 of their support (office seed 1 000138 with 2
#: references, office off the path 000080 with 3) or at 0.97 of their keypoint inliers
#: (office-moving 000267, 1.9 m off); the right poses of tum-fr1-rpy and 7-Scenes-50 have none
#: (their far rivals reach <= 0.98 / 0.87); the right poses it costs are coin flips of the same
#: corridor (server/engine/README.md, "Ambiguity")
AMBIGUOUS_SUPPORT = 0.98
AMBIGUOUS_INLIERS = 0.95
#: the most confidence an ambiguous pose has (two places equally supported): below any
#: ``min_confidence`` but the permissive ones (a robot whose filter can tell the places apart
#: may ask for it with min_confidence <= 0.5)
AMBIGUOUS_CONFIDENCE = 0.5


class Verifier:
    """Chooses among aligned hypotheses and decides whether to trust the result (the
    thresholds other than ``min_confidence`` are arguments for the tests only: the engine
    uses the module's constants)."""

    def __init__(self, inlier_threshold: float = INLIER_THRESHOLD, min_support: float = MIN_SUPPORT,
                 min_confidence: float = calibration.MIN_CONFIDENCE, agree_m: float = 0.05, agree_deg: float = 2.0,
                 sparse_fraction: float = SPARSE_FRACTION, sparse_min_inliers: int = SPARSE_MIN_INLIERS,
                 sparse_accept: int = SPARSE_ACCEPT, sparse_min_support: float = SPARSE_MIN_SUPPORT):
        self.inlier_threshold = float(inlier_threshold)
        self.min_support = float(min_support)
        self.min_confidence = float(min_confidence)
        self.agree_m, self.agree_deg = float(agree_m), float(agree_deg)
        self.sparse_fraction, self.sparse_min_inliers = float(sparse_fraction), int(sparse_min_inliers)
        self.sparse_accept, self.sparse_min_support = int(sparse_accept), float(sparse_min_support)

    def support(self, points: np.ndarray, finest: lm.Level, opts: lm.LMOptions,
                result: lm.AlignResult) -> float:
        """Support of an aligned hypothesis (0 when the alignment failed)."""
        if not result.success:
            return 0.0
        return support_fraction(points, finest, result.T_cam_map, opts, self.inlier_threshold)

    def prescore(self, points: np.ndarray, levels: list[lm.Level], opts: lm.LMOptions,
                 T_cam_map: Pose, rough: bool = False) -> float:
        """Support of an unrefined start on the second-finest level (its wider basin
        tolerates the few centimetres a PnP pose is off), on the coarsest for a ``rough``
        start: orders the hypotheses before any alignment runs."""
        level = levels[0] if rough else (levels[-2] if len(levels) > 1 else levels[-1])
        return support_fraction(points, level, T_cam_map, opts, self.inlier_threshold)

    def __call__(self, hypotheses: list[Hypothesis], results: list[lm.AlignResult],
                 supports: list[float], sparse: list[int] | None = None) -> Verdict:
        """``sparse``: per result, the query keypoints whose matched map points reproject
        onto them at its pose (``QueryMatches.inliers``; None: no keypoints)."""
        ok = [i for i, r in enumerate(results) if r.success]
        if not ok:
            why = "; ".join(f"{h.source}: {r.status} ({r.message})" for h, r in zip(hypotheses, results))
            return Verdict(False, None, None, None, 0.0, 0.0, f"alignment failed: {why or 'no hypotheses'}")
        keypoints = sparse is not None
        sparse = list(sparse) if keypoints else [0] * len(results)
        ok = candidates(results, sparse, self.sparse_fraction, self.sparse_min_inliers)
        best = choose(results, supports, sparse, ok, self.min_support)
        res, sup, sp = results[best], supports[best], sparse[best]
        poses = [r.T_cam_map.inverse() for r in results]   # T_map_cam of every result
        T_map_cam = poses[best]
        feats = verdict_features(poses, supports, sparse, ok, best, self.agree_m, self.agree_deg,
                                 confidence_covariance_cam(res))
        conf = confidence(feats, keypoints)
        # wide baselines: dense features that differ between the views, keypoints agree
        sparse_ok = (sp >= self.sparse_accept and sup >= self.sparse_min_support) or (
            sp >= STRONG_KEYPOINTS * self.sparse_accept and sup >= WEAK_SUPPORT)
        cov = covariance_map_cam(pose_covariance_cam(res), res.T_cam_map)
        src = hypotheses[best].source
        rival = ambiguous_rival(poses, supports, sparse, ok, best,
                                not keypoints or max(supports[i] for i in ok) >= self.min_support)
        ambiguity, T_rival = "", None
        if rival is not None:  # two places alike: a coin flip, whatever each alone scores
            conf = min(conf, AMBIGUOUS_CONFIDENCE)
            T_rival = poses[rival]
            dt, dr = T_map_cam.distance(T_rival)
            ambiguity = (f"ambiguous: {hypotheses[rival].source} (support {supports[rival]:.2f}, "
                         f"{sparse[rival]} keypoint inliers) is {dt:.2f} m / {dr:.1f} deg away; ")
        if sup < self.min_support and not sparse_ok:
            return Verdict(False, best, None, None, conf, sup,
                           f"support {sup:.2f} below {self.min_support:.2f}, {sp} keypoint inliers "
                           f"(best: {src})", feats)
        if conf < self.min_confidence:
            return Verdict(False, best, None, None, conf, sup,
                           f"{ambiguity}confidence {conf:.3f} below {self.min_confidence:.3f} (support "
                           f"{sup:.2f}, {sp} keypoint inliers, best: {src})", feats)
        if cov is None:
            return Verdict(False, best, None, None, conf, sup,
                           "degenerate geometry (singular Hessian)", feats)
        return Verdict(True, best, T_map_cam, cov, conf, sup,
                       f"{ambiguity}from {src}: {res.status}, support {sup:.2f}, {sp} keypoint inliers, "
                       f"{feats['agreeing']} agreeing", feats, T_rival)
