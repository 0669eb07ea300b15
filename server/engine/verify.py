"""Hypotheses and verdict: pick the best alignment, its covariance and a confidence, or say
``not_localized`` rather than return a wrong pose.

Each hypothesis is aligned on the points of the references nearest to it. The one with the highest *support* wins (the
fraction of the selected points that project into the query with a squared feature residual
below ``inlier_threshold`` at the finest level; ties: lowest cost). Support, not the robust
cost, decides because the cost is weighted by the query's confidence, which a wrong pose can
lower by looking at textureless parts of the image. The
covariance is ``sigma2 * inv(H)`` of the Gauss-Newton Hessian (residual variance scaled),
moved from the solver's left perturbation of ``T_cam_map`` to the left perturbation of
``T_map_cam``: with ``T_cam_map <- exp(d) T_cam_map``, ``T_map_cam <- exp(-Ad(T_map_cam) d)
T_map_cam``. Confidence grows with support and with the agreement of other hypotheses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Pose

from . import lm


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


def support_fraction(points: np.ndarray, level: lm.Level, T_cam_map: Pose, opts: lm.LMOptions,
                     threshold: float) -> float:
    """Fraction of ``points`` (N, 3) with a valid projection and |r|^2 < ``threshold``."""
    if len(points) == 0:
        return 0.0
    ev = lm.evaluate(points, level, T_cam_map, opts)
    return float(np.mean(ev.valid & (ev.sq_norms < threshold)))


def covariance_map_cam(H: np.ndarray, sigma2: float, T_cam_map: Pose) -> np.ndarray | None:
    """(6, 6) covariance of the left perturbation of T_map_cam over (x, y, z, rx, ry, rz), or
    None when H is singular or the numbers are not finite."""
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (6, 6) or not np.all(np.isfinite(H)) or not np.isfinite(sigma2):
        return None
    try:
        if np.linalg.cond(H) > 1e14:
            return None
        cov_d = sigma2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return None
    A = T_cam_map.inverse().adjoint()
    cov = A @ cov_d @ A.T
    return 0.5 * (cov + cov.T)


class Verifier:
    """Chooses among aligned hypotheses and decides whether to trust the result."""

    def __init__(self, inlier_threshold: float = 0.5, min_support: float = 0.25,
                 min_confidence: float = 0.2, agree_m: float = 0.05, agree_deg: float = 2.0,
                 sparse_fraction: float = 0.3, sparse_min_inliers: int = 8,
                 sparse_accept: int = 20, sparse_min_support: float = 0.2):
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
        sparse = list(sparse) if sparse is not None else [0] * len(results)
        most = max(sparse[i] for i in ok)
        if most >= self.sparse_min_inliers:  # a pose the keypoints contradict is out
            ok = [i for i in ok if sparse[i] >= self.sparse_fraction * most]
        best = max(ok, key=lambda i: (supports[i], -results[i].cost))
        res, sup, sp = results[best], supports[best], sparse[best]
        T_map_cam = res.T_cam_map.inverse()
        agree = sum(
            1 for i in ok if i != best
            and (lambda d: d[0] <= self.agree_m and d[1] <= self.agree_deg)(
                results[i].T_cam_map.inverse().distance(T_map_cam))
        )
        ms = max(self.min_support, 0.05)  # confidence 0 at half the threshold, 1 at twice it
        conf = float(np.clip((sup - 0.5 * ms) / (1.5 * ms), 0.0, 1.0))
        if len(ok) > 1:
            conf = float(np.clip(conf * (0.8 + 0.2 * agree / (len(ok) - 1)) + 0.1 * (agree > 0), 0, 1))
        # wide baselines: dense features that differ between the views, keypoints agree
        sparse_ok = sp >= self.sparse_accept and sup >= self.sparse_min_support
        if sparse_ok:
            conf = max(conf, float(np.clip((sp - 0.5 * self.sparse_accept) / (1.5 * self.sparse_accept), 0, 1)))
        cov = covariance_map_cam(res.H, res.sigma2, res.T_cam_map)
        src = hypotheses[best].source
        if sup < self.min_support and not sparse_ok:
            return Verdict(False, best, None, None, conf, sup,
                           f"support {sup:.2f} below {self.min_support:.2f}, {sp} keypoint inliers "
                           f"(best: {src})")
        if conf < self.min_confidence:
            return Verdict(False, best, None, None, conf, sup, f"confidence {conf:.2f} too low")
        if cov is None:
            return Verdict(False, best, None, None, conf, sup, "degenerate geometry (singular Hessian)")
        return Verdict(True, best, T_map_cam, cov, conf, sup,
                       f"from {src}: {res.status}, support {sup:.2f}, {sp} keypoint inliers, "
                       f"{agree} agreeing")
