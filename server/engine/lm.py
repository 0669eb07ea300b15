"""Dense feature alignment: damped Gauss-Newton / Levenberg-Marquardt over SE(3) (numpy).

The unknown is ``T_cam_map`` (map -> query camera). Residuals are, for each 3-D point ``p``,
``r = F_query(pi(T_cam_map p)) - f_ref`` (C,), with ``F_query`` sampled bilinearly. The
per-point cost is ``w * rho(|r|^2)`` with ``w = conf_ref * conf_query`` and a robust ``rho``;
points that leave the image (or fall behind the camera) cost ``conf_ref * rho(4)``, the cost
of the worst residual between unit-norm features, so that pushing points out is never a gain.

Updates are on the left, ``T_cam_map <- exp(delta) @ T_cam_map`` with ``delta = (v, w)`` in
the camera frame, so ``|v|`` is (to first order) the motion of the camera centre in metres.
The ladder, as in PixLoc: ``optimizer_step`` (pure, Cholesky -> LU/lstsq fallback) under an
adaptive damping loop (accept: lambda / 10, reject: lambda * 10), coarse to fine over levels.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .sampling import check_feature_map, sample, sample_scalar, sample_with_gradient

log = logging.getLogger(__name__)

#: Squared residual norm charged for a point without a valid projection (unit-norm features).
INVALID_SQ_NORM = 4.0
SUCCESS = ("converged", "max_iterations")


# --------------------------------------------------------------------------- robust losses
def _squared(x, s):
    return x, np.ones_like(x)


def _cauchy(x, s):
    s2 = s * s
    return s2 * np.log1p(x / s2), 1.0 / (1.0 + x / s2)


def _barron0(x, s):
    # Barron's general loss at alpha = 0 on the squared norm, scaled as in PixLoc:
    # s^2 * log(1 + x / (2 s^2)) (derivative scaled by 2 so that rho'(0) = 1).
    s2 = s * s
    return 2.0 * s2 * np.log1p(0.5 * x / s2), 1.0 / (1.0 + 0.5 * x / s2)


def _huber(x, s):
    r = np.sqrt(np.maximum(x, 0.0))
    rho = np.where(r <= s, x, 2.0 * s * r - s * s)
    d = np.where(r <= s, 1.0, s / np.maximum(r, 1e-12))
    return rho, d


LOSSES = {"squared": _squared, "cauchy": _cauchy, "barron0": _barron0, "huber": _huber}


def robust_loss(name: str, x: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """rho(x) and rho'(x) of squared norms ``x`` (N,); ``name`` in ``LOSSES``."""
    try:
        fn = LOSSES[name]
    except KeyError:
        raise ValueError(f"unknown loss {name!r}; valid: {sorted(LOSSES)}") from None
    return fn(np.asarray(x, dtype=np.float64), float(scale))


# --------------------------------------------------------------------------- problem
@dataclass(frozen=True)
class Level:
    """One level of an alignment problem (N points, C channels).

    ref_features (N, C) float32/16, ref_conf (N,) float, query_features (C, H, W) float32,
    query_conf (H, W) float32 or None, camera: the query camera scaled to (W, H).
    """

    ref_features: np.ndarray
    ref_conf: np.ndarray
    query_features: np.ndarray
    query_conf: np.ndarray | None
    camera: Camera

    def __post_init__(self) -> None:
        q = check_feature_map(self.query_features, "query_features")
        f = np.asarray(self.ref_features)
        if f.ndim != 2 or f.shape[1] != q.shape[0]:
            raise ValueError(f"ref_features must be (N, {q.shape[0]}), got {f.shape}")
        conf = np.asarray(self.ref_conf, dtype=np.float32).reshape(-1)
        if conf.shape != (len(f),):
            raise ValueError(f"ref_conf must be ({len(f)},), got {np.shape(self.ref_conf)}")
        if self.query_conf is not None and np.shape(self.query_conf) != q.shape[1:]:
            raise ValueError(f"query_conf must be {q.shape[1:]}, got {np.shape(self.query_conf)}")
        if (self.camera.width, self.camera.height) != (q.shape[2], q.shape[1]):
            raise ValueError(
                f"camera is {self.camera.width}x{self.camera.height}, "
                f"features are {q.shape[2]}x{q.shape[1]}"
            )
        object.__setattr__(self, "ref_features", f.astype(np.float32, copy=False))
        object.__setattr__(self, "ref_conf", conf)


@dataclass(frozen=True)
class Anchors:
    """Sparse keypoint observations added to the dense cost: map points (M, 3) float64 seen
    at pixels (M, 2) of ``camera`` (the full-resolution query camera). Each costs
    ``weight * s^2 * log(1 + |e|^2 / s^2)`` for a reprojection error ``e`` (px), Cauchy with
    ``s = scale_px``, so a wrong match cannot pull far. They hold the pose where the dense
    features are flat or mislead (wide baselines), the dense term refines where they agree."""

    points: np.ndarray
    uv: np.ndarray
    camera: Camera
    weight: float = 0.1
    scale_px: float = 2.0

    def __post_init__(self) -> None:
        p, uv = np.asarray(self.points, np.float64), np.asarray(self.uv, np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or uv.shape != (len(p), 2):
            raise ValueError(f"Anchors: points (M, 3) and uv (M, 2) expected, got {p.shape}, {uv.shape}")
        if not (self.weight >= 0 and self.scale_px > 0):
            raise ValueError(f"Anchors: weight >= 0 and scale_px > 0 expected, got {self.weight}, {self.scale_px}")
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "uv", uv)

    def terms(self, T_cam_map: Pose, jacobians: bool):
        """-> cost, and with ``jacobians`` also g (6,), H (6, 6) over the left perturbation."""
        p_cam = T_cam_map.transform(self.points)
        s2 = self.scale_px ** 2
        if not len(p_cam):
            return (0.0, np.zeros(6), np.zeros((6, 6))) if jacobians else (0.0, None, None)
        uv, in_front, J_uv = self.camera.project_with_jacobian(p_cam)
        e = uv - self.uv
        sq = np.where(in_front, np.einsum("nc,nc->n", e, e), 1e4 * s2)
        cost = float(self.weight * s2 * np.sum(np.log1p(sq / s2)))
        if not jacobians:
            return cost, None, None
        m = in_front
        w = self.weight / (1.0 + sq[m] / s2)
        J = pose_jacobian(J_uv[m], p_cam[m])                              # (m, 2, 6)
        g = np.einsum("n,nci,nc->i", w, J, e[m])
        H = np.einsum("n,nci,ncj->ij", w, J, J)
        return cost, g, H


@dataclass(frozen=True)
class LMOptions:
    loss: str = "barron0"
    loss_scale: float = 0.1
    max_iterations: int = 30
    lambda_init: float = 1e-2
    lambda_min: float = 1e-6
    lambda_max: float = 1e4
    step_tol_m: float = 0.005
    step_tol_deg: float = 0.05
    min_points: int = 10
    margin: float = 2.0
    max_shift_m: float = 3.0
    max_shift_deg: float = 90.0

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise ValueError(f"unknown loss {self.loss!r}; valid: {sorted(LOSSES)}")
        if self.margin < 1.0:
            raise ValueError(f"margin must be >= 1, got {self.margin}")


@dataclass(frozen=True)
class AlignResult:
    """Outcome of ``align`` (scipy-like): ``success`` iff status is converged/max_iterations.

    ``H`` (6, 6) is the Gauss-Newton Hessian at the solution over the left perturbation of
    ``T_cam_map`` (finest level used) and ``sigma2`` the weighted residual variance, so
    ``sigma2 * inv(H)`` approximates the covariance of that perturbation.
    """

    T_cam_map: Pose
    status: str
    message: str
    cost: float
    iterations: int
    num_points: int
    H: np.ndarray
    sigma2: float
    history: tuple = field(default=(), repr=False)
    #: per valid point at the solution (finest level): its score ``w rho' J^T r`` (n, 6),
    #: its projection (n, 2) in that level's pixels and d uv / d delta (n, 2, 6), for
    #: ``pose_covariance``
    scores: np.ndarray | None = field(default=None, repr=False, compare=False)
    score_uv: np.ndarray | None = field(default=None, repr=False, compare=False)
    score_J: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def success(self) -> bool:
        return self.status in SUCCESS


@dataclass
class Evaluation:
    cost: float
    valid: np.ndarray
    sq_norms: np.ndarray      # (N,) |r|^2 (INVALID_SQ_NORM where invalid)
    weights: np.ndarray       # (N,) conf_ref * conf_query (conf_ref where invalid)
    residuals: np.ndarray | None = None   # (N, C)
    J_pose: np.ndarray | None = None      # (N, 2, 6) d uv / d delta
    grad_uv: np.ndarray | None = None     # (N, C, 2)
    uv: np.ndarray | None = None          # (N, 2) projections (level pixels)


def _check_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    return p


def evaluate(points: np.ndarray, level: Level, T_cam_map: Pose, opts: LMOptions,
             jacobians: bool = False) -> Evaluation:
    """Cost (and optionally residuals and Jacobians) of ``T_cam_map`` on one level.

    points (N, 3) float64 map frame."""
    p_cam = T_cam_map.transform(points)
    if jacobians:
        uv, _, J_uv = level.camera.project_with_jacobian(p_cam)
    else:
        uv, _ = level.camera.project(p_cam)
    in_front = p_cam[:, 2] > 1e-3
    if jacobians:
        feats, grad, valid = sample_with_gradient(level.query_features, uv, opts.margin)
    else:
        feats, valid = sample(level.query_features, uv, opts.margin)
        grad = None
    valid &= in_front & np.all(np.isfinite(feats), axis=1)
    r = feats - level.ref_features
    sq = np.where(valid, np.einsum("nc,nc->n", r, r).astype(np.float64), INVALID_SQ_NORM)
    w = level.ref_conf.astype(np.float64)
    if level.query_conf is not None:
        w = np.where(valid, w * sample_scalar(level.query_conf, uv), w)
    rho, _ = robust_loss(opts.loss, sq, opts.loss_scale)
    ev = Evaluation(float(np.sum(w * rho)), valid, sq, w)
    if jacobians:
        ev.residuals, ev.J_pose, ev.grad_uv, ev.uv = r, pose_jacobian(J_uv, p_cam), grad, uv
    return ev


def pose_jacobian(J_uv: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    """d uv / d delta (N, 2, 6) from d uv / d p_cam (N, 2, 3): d p_cam / d delta = [I, -[p_cam]x]
    for the left update exp(delta) @ T, and a row ``a`` of ``J_uv`` times ``-[p]x`` is
    ``p x a``, written out per component (a batched (2, 3) x (3, 3) product costs more)."""
    J = np.empty((len(p_cam), 2, 6))
    J[:, :, :3] = J_uv
    px, py, pz = p_cam[:, 0:1], p_cam[:, 1:2], p_cam[:, 2:3]   # (N, 1): both rows at once
    a0, a1, a2 = J_uv[:, :, 0], J_uv[:, :, 1], J_uv[:, :, 2]
    J[:, :, 3] = py * a2 - pz * a1
    J[:, :, 4] = pz * a0 - px * a2
    J[:, :, 5] = px * a1 - py * a0
    return J


def residual_jacobian(ev: Evaluation) -> np.ndarray:
    """(N, C, 6) Jacobian of the residuals w.r.t. the left perturbation (for tests/analysis)."""
    return ev.grad_uv @ ev.J_pose


def normal_equations(ev: Evaluation, opts: LMOptions) -> tuple[np.ndarray, np.ndarray, float]:
    """-> gradient g (6,), Gauss-Newton Hessian H (6, 6) and sigma2 (weighted residual variance)
    over the valid points (IRLS weights ``w * rho'``).

    Per point the residual Jacobian is ``G J`` (C x 2 feature gradient times the 2 x 6 d uv /
    d delta), so ``H = sum w J^T (G^T G) J`` and ``g = sum w J^T G^T r``: with the rows ``J_u``,
    ``J_v`` of ``J`` and the three numbers of ``G^T G`` that is two (6, n) x (n, 6) products
    (one BLAS call each instead of n small matrix products)."""
    m = ev.valid
    _, drho = robust_loss(opts.loss, ev.sq_norms[m], opts.loss_scale)
    wt = ev.weights[m] * drho
    # the per-point products over all N points, then the valid ones (no copy of the (N, C)
    # arrays; an invalid point's non-finite numbers are dropped with it)
    Gu, Gv, r = ev.grad_uv[:, :, 0], ev.grad_uv[:, :, 1], ev.residuals
    guu = np.einsum("nc,nc->n", Gu, Gu)[m] * wt
    guv = np.einsum("nc,nc->n", Gu, Gv)[m] * wt
    gvv = np.einsum("nc,nc->n", Gv, Gv)[m] * wt
    Jp = ev.J_pose[m]                             # (n, 2, 6) float64
    Ju, Jv = Jp[:, 0], Jp[:, 1]
    H = Ju.T @ (Ju * guu[:, None] + Jv * guv[:, None]) + Jv.T @ (Ju * guv[:, None] + Jv * gvv[:, None])
    g = Ju.T @ (np.einsum("nc,nc->n", Gu, r)[m] * wt) + Jv.T @ (np.einsum("nc,nc->n", Gv, r)[m] * wt)
    dof = max(int(m.sum()) * r.shape[1] - 6, 1)
    sigma2 = float(np.sum(wt * ev.sq_norms[m]) / dof)
    return g, H, sigma2


def score_terms(ev: Evaluation, opts: LMOptions) -> tuple[np.ndarray, np.ndarray]:
    """Per valid point, its term of the gradient ``w rho' J^T r`` (n, 6) (they sum to ``g``
    of ``normal_equations``) and its projection (n, 2): what ``pose_covariance`` clusters.
    Needs an evaluation with jacobians."""
    m = ev.valid
    _, drho = robust_loss(opts.loss, ev.sq_norms[m], opts.loss_scale)
    wt = ev.weights[m] * drho
    Gtr = (np.transpose(ev.grad_uv[m], (0, 2, 1)) @ ev.residuals[m][:, :, None])[:, :, 0]
    psi = np.einsum("nki,nk->ni", ev.J_pose[m], Gtr.astype(np.float64) * wt[:, None])
    return psi, ev.uv[m]


def _cells(uv: np.ndarray, cell_px: float) -> tuple[np.ndarray, int]:
    """Cell index (n,) of each projection on a grid of ``cell_px`` pixels, and the count."""
    key = np.floor(np.asarray(uv, np.float64) / cell_px).astype(np.int64)
    _, inv = np.unique(key[:, 0] * (1 << 32) + key[:, 1], return_inverse=True)
    return inv.reshape(-1), int(inv.max()) + 1 if len(inv) else 0


def pose_covariance(result: "AlignResult", cell_px: float, floor_px: float,
                    common: float = 0.0) -> np.ndarray | None:
    """(6, 6) covariance of the left perturbation ``delta`` of ``result.T_cam_map`` (solver
    frame), or None (failed alignment, singular Hessian, non-finite numbers).

    ``S + (floor_px^2 + common * s2) Ibar^-1`` (engine README, "Covariance"):

    - ``S = H^-1 B H^-1``, the spread of the dense residuals, cluster-robust:
      ``B = G/(G-1) sum_c s_c s_c^T``, ``s_c`` the sum of the score terms ``w rho' J^T r`` of
      the points projecting into image cell ``c`` (``cell_px`` pixels of the finest level,
      ``G`` cells). Neighbouring residuals are correlated (the features are smooth over a
      few pixels, a misplaced map point shifts its neighbours' residuals alike), so points
      of one cell are not independent observations: ``sigma2 H^-1``, which treats them so,
      was 5-10x too small in standard deviation;
    - ``Ibar^-1``, ``Ibar = mean_c Jbar_c^T Jbar_c`` with ``Jbar_c`` the mean d uv / d delta
      (2, 6) of the cell's points: the covariance of a pose whose every cell is off by the
      same 1 pixel (of the finest level), an error common to the whole view that no spread
      of the residuals can show (the optimum absorbs it). It keeps the geometry of the view
      (depth, spread of the points) but not their number. Its variance (px^2):
    - ``floor_px^2``, a constant, and/or ``common * s2``: ``s2 = G tr(Ibar S) / 6`` is the
      pixel variance per cell that ``S`` implies (``S = s2 Ibar^-1 / G`` for independent
      cells of s2 px^2 each), and cells whose errors share a part of correlation ``rho``
      have a common part of ``rho / (1 - rho) * s2`` that ``S`` does not see: ``common`` is
      that ratio (the effective number of independent cells is then ``G / (1 + (G-1) rho)``).
    """
    if not result.success or result.scores is None or len(result.scores) < 6:
        return None
    H = np.asarray(result.H, np.float64)
    if H.shape != (6, 6) or not np.all(np.isfinite(H)):
        return None
    try:
        if np.linalg.cond(H) > 1e14:
            return None
        H_inv = np.linalg.inv(H)
        cell, G = _cells(result.score_uv, cell_px)
        S = np.zeros((G, 6))
        np.add.at(S, cell, result.scores)
        B = S.T @ S * (G / max(G - 1, 1))
        J = np.zeros((G, 2, 6))
        np.add.at(J, cell, np.asarray(result.score_J, np.float64))
        J /= np.bincount(cell, minlength=G)[:, None, None]
        info = np.einsum("gki,gkj->ij", J, J) / G
        if np.linalg.cond(info) > 1e14:
            return None
        sandwich = H_inv @ B @ H_inv
        var_px = floor_px ** 2
        if common:
            var_px = var_px + common * G * float(np.trace(info @ sandwich)) / 6.0
        cov = sandwich + var_px * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(cov)):
        return None
    return 0.5 * (cov + cov.T)


def optimizer_step(g: np.ndarray, H: np.ndarray, lambda_: float, eps: float = 1e-9) -> np.ndarray:
    """The damped step ``delta = -(H + lambda * diag(H)) ^ -1 g`` (6,), a pure function.

    Cholesky first; if the damped matrix is not positive definite, LU (``np.linalg.solve``);
    if it is singular, least squares. Non-finite inputs give a zero step."""
    g = np.asarray(g, dtype=np.float64)
    H = np.asarray(H, dtype=np.float64)
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
        return np.zeros_like(g)
    diag = np.clip(np.diag(H), eps, None) * lambda_
    A = H + np.diag(diag)
    try:
        L = np.linalg.cholesky(A)
        return -np.linalg.solve(L.T, np.linalg.solve(L, g))
    except np.linalg.LinAlgError:
        pass
    try:
        return -np.linalg.solve(A, g)
    except np.linalg.LinAlgError:
        return -np.linalg.lstsq(A, g, rcond=None)[0]


def _shift(T_a: Pose, T_b: Pose) -> tuple[float, float]:
    """Camera-centre distance (m) and rotation angle (deg) between two T_cam_map."""
    return T_a.inverse().distance(T_b.inverse())


def _with_anchors(ev: Evaluation, anchors: Anchors | None, T: Pose, jacobians: bool):
    """The evaluation's cost plus the anchors' (and their g, H when ``jacobians``)."""
    if anchors is None:
        return ev.cost, None, None
    c, g, H = anchors.terms(T, jacobians)
    return ev.cost + c, g, H


def solve_level(points: np.ndarray, level: Level, T_init: Pose, opts: LMOptions,
                T_origin: Pose | None = None, anchors: Anchors | None = None) -> AlignResult:
    """Levenberg-Marquardt on one level from ``T_init`` (T_cam_map); ``anchors`` add sparse
    reprojection terms to the dense cost."""
    T_origin = T_origin or T_init
    T, lam = T_init, opts.lambda_init
    ev = evaluate(points, level, T, opts, jacobians=True)
    cost, g_a, H_a = _with_anchors(ev, anchors, T, True)
    history = [cost]
    status, message, it = "max_iterations", "reached the iteration limit", 0
    g = H = None
    sigma2 = float("nan")
    for it in range(1, opts.max_iterations + 1):
        n_valid = int(ev.valid.sum())
        if n_valid < opts.min_points:
            status, message = "too_few_points", f"{n_valid} valid points (< {opts.min_points})"
            break
        g, H, sigma2 = normal_equations(ev, opts)
        if g_a is not None:
            g, H = g + g_a, H + H_a
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
            status, message = "nan", "non-finite gradient or Hessian"
            break
        while True:
            delta = optimizer_step(g, H, lam)
            T_new = Pose.exp(delta) @ T
            # the trial carries its Jacobians: most trials are accepted (then they are the next
            # linearisation) and a trial's cost is the same number either way
            trial = evaluate(points, level, T_new, opts, jacobians=True)
            trial_cost = _with_anchors(trial, anchors, T_new, False)[0]
            if np.isfinite(trial_cost) and trial_cost <= cost:
                lam = max(lam / 10.0, opts.lambda_min)
                break
            lam *= 10.0
            if lam > opts.lambda_max:
                break
        if lam > opts.lambda_max:
            status, message = "converged", "no decreasing step (damping at its limit)"
            break
        T, ev = T_new, trial
        cost, g_a, H_a = _with_anchors(ev, anchors, T, True)
        history.append(cost)
        dt, dr = np.linalg.norm(delta[:3]), np.degrees(np.linalg.norm(delta[3:]))
        sm, sd = _shift(T_origin, T)
        if sm > opts.max_shift_m or sd > opts.max_shift_deg:
            status, message = "diverged", f"moved {sm:.2f} m / {sd:.1f} deg from the start"
            break
        if dt < opts.step_tol_m and dr < opts.step_tol_deg:
            status, message = "converged", f"step {dt * 1e3:.2f} mm / {dr:.3f} deg"
            break
    n_valid = int(ev.valid.sum())
    if status in SUCCESS:
        if n_valid < opts.min_points:
            status, message = "too_few_points", f"{n_valid} valid points (< {opts.min_points})"
        else:
            g, H, sigma2 = normal_equations(ev, opts)
    if H is None:
        H = np.zeros((6, 6))
    scores = score_uv = score_J = None
    if status in SUCCESS:
        scores, score_uv = score_terms(ev, opts)
        score_J = ev.J_pose[ev.valid]
    return AlignResult(T, status, message, cost, it, n_valid, H, sigma2, tuple(history),
                       scores, score_uv, score_J)


def align(points: np.ndarray, levels: list[Level], T_init: Pose, opts: LMOptions,
          anchors: Anchors | None = None) -> AlignResult:
    """Coarse to fine: ``levels`` ordered as they are run (coarsest first).

    points (N, 3) float64 map frame; T_init: initial T_cam_map. A level with too few valid
    points is skipped (the pose carries over) unless it is the last; divergence or NaN stop."""
    pts = _check_points(points)
    if not levels:
        raise ValueError("align needs at least one level")
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        bad = "no points" if len(pts) == 0 else "non-finite points"
        return AlignResult(T_init, "too_few_points" if len(pts) == 0 else "nan", bad,
                           float("inf"), 0, 0, np.zeros((6, 6)), float("nan"))
    T, total_it, result = T_init, 0, None
    for i, level in enumerate(levels):
        if len(level.ref_features) != len(pts):
            raise ValueError(f"level {i}: {len(level.ref_features)} features for {len(pts)} points")
        last = i == len(levels) - 1  # the finest level alone: the dense term is the precise one
        result = solve_level(pts, level, T, opts, T_origin=T_init,
                             anchors=None if last and len(levels) > 1 else anchors)
        total_it += result.iterations
        log.debug("level %d: %s (%s), cost %.4g, %d its", i, result.status, result.message,
                  result.cost, result.iterations)
        if result.status in ("diverged", "nan"):
            break
        if result.status == "too_few_points" and i < len(levels) - 1:
            continue
        T = result.T_cam_map
    return AlignResult(result.T_cam_map, result.status, result.message, result.cost, total_it,
                       result.num_points, result.H, result.sigma2, result.history,
                       result.scores, result.score_uv, result.score_J)
