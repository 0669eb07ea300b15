"""The dense LM solver: Jacobians, convergence, reject path, degenerate inputs, scipy agreement."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.server.engine import lm
from cloudvision_vps.server.engine.sampling import sample

from synthetic import RoomScene, orbit_poses, perturb, simple_features

CAM = Camera.pinhole(160, 120, 120.0, 120.0, 79.5, 59.5)


def _problem(dt=0.05, dr=2.0, seed=0, strides=(1, 2, 4), n_points=600):
    """Query perturbed from a database image; reference features from the database image."""
    rng = np.random.default_rng(seed)
    scene = RoomScene(seed)
    T_ref = orbit_poses(6)[seed % 6]
    T_q = perturb(T_ref, dt, dr, rng)
    img_ref, _ = scene.render(CAM, T_ref)
    img_q, _ = scene.render(CAM, T_q)
    pts = scene.points(0.04).astype(np.float64)
    _, vis = CAM.project(T_ref.inverse().transform(pts))
    pts = pts[vis]
    pts = pts[rng.choice(len(pts), min(n_points, len(pts)), replace=False)]
    f_ref, c_ref = simple_features(img_ref, strides)
    f_q, c_q = simple_features(img_q, strides)
    levels = []
    for s, fr, cr, fq, cq in zip(strides, f_ref, c_ref, f_q, c_q):
        cam_l = CAM.scaled(fq.shape[2] / CAM.width, fq.shape[1] / CAM.height)
        uv, _ = cam_l.project(T_ref.inverse().transform(pts))
        feats, _ = sample(fr, uv)
        levels.append(lm.Level(feats, np.full(len(pts), 0.9), fq, cq, cam_l))
    return pts, levels[::-1], T_ref.inverse(), T_q.inverse()


def _errors(T_cam_map_est: Pose, T_cam_map_true: Pose):
    return T_cam_map_est.inverse().distance(T_cam_map_true.inverse())


def test_jacobian_matches_finite_differences():
    pts, levels, T0, T_true = _problem(dt=0.02, dr=1.0)
    level = levels[-1]
    opts = lm.LMOptions(loss="squared")
    ev = lm.evaluate(pts, level, T0, opts, jacobians=True)
    J = lm.residual_jacobian(ev)  # (N, C, 6)
    eps = 1e-5
    m = ev.valid
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        ep = lm.evaluate(pts, level, Pose.exp(d) @ T0, opts, jacobians=True)
        em = lm.evaluate(pts, level, Pose.exp(-d) @ T0, opts, jacobians=True)
        fd = (ep.residuals - em.residuals) / (2 * eps)
        # bilinear interpolation is only piecewise smooth; central-difference gradients
        # approximate its derivative: compare in aggregate
        num = np.linalg.norm(fd[m] - J[m, :, k])
        den = np.linalg.norm(fd[m])
        assert num / den < 0.15, (k, num / den)


def test_jacobian_projection_part_exact():
    """d uv / d delta against finite differences of the projection (exact)."""
    pts, levels, T0, _ = _problem()
    level = levels[-1]
    ev = lm.evaluate(pts, level, T0, lm.LMOptions(), jacobians=True)
    eps = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        up, _ = level.camera.project((Pose.exp(d) @ T0).transform(pts))
        um, _ = level.camera.project((Pose.exp(-d) @ T0).transform(pts))
        np.testing.assert_allclose((up - um) / (2 * eps), ev.J_pose[:, :, k], rtol=1e-4, atol=1e-3)


def test_normal_equations_are_the_sums_over_the_valid_points():
    """g and H against the textbook sums ``sum w rho' J^T r``, ``sum w rho' J^T J`` over the
    residual Jacobian (N, C, 6); an invalid point's non-finite gradient is dropped with it."""
    pts, levels, T0, _ = _problem(dt=0.03, dr=1.5)
    opts = lm.LMOptions()
    ev = lm.evaluate(pts, levels[-1], T0, opts, jacobians=True)
    bad = np.flatnonzero(ev.valid)[:5]
    ev.valid[bad] = False
    ev.grad_uv[bad] = np.nan
    ev.residuals[bad[:2]] = np.inf
    g, H, sigma2 = lm.normal_equations(ev, opts)
    m = ev.valid
    _, drho = lm.robust_loss(opts.loss, ev.sq_norms[m], opts.loss_scale)
    wt = ev.weights[m] * drho
    J = (ev.grad_uv[m].astype(np.float64) @ ev.J_pose[m])          # (n, C, 6)
    r = ev.residuals[m].astype(np.float64)
    np.testing.assert_allclose(H, np.einsum("n,nci,ncj->ij", wt, J, J), rtol=1e-5)
    np.testing.assert_allclose(g, np.einsum("n,nci,nc->i", wt, J, r), rtol=1e-5,
                               atol=1e-6 * np.abs(g).max())
    assert np.isclose(sigma2, np.sum(wt * ev.sq_norms[m]) / (m.sum() * r.shape[1] - 6))


def test_pose_jacobian_is_the_product_with_the_se3_generator():
    rng = np.random.default_rng(3)
    J_uv, p_cam = rng.normal(size=(50, 2, 3)), rng.normal(size=(50, 3))
    from cloudvision_vps.geometry import skew
    np.testing.assert_allclose(lm.pose_jacobian(J_uv, p_cam),
                               np.concatenate([J_uv, -J_uv @ skew(p_cam)], axis=2), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_coarse_to_fine(seed):
    pts, levels, T0, T_true = _problem(dt=0.08, dr=3.0, seed=seed)
    res = lm.align(pts, levels, T0, lm.LMOptions())
    assert res.success, res.message
    dt, dr = _errors(res.T_cam_map, T_true)
    assert dt < 0.005 and dr < 0.1, (dt, dr)
    assert res.history[-1] <= res.history[0]
    assert np.all(np.linalg.eigvalsh(res.H) > 0)


def test_align_returns_the_score_terms_of_its_solution():
    """Per-point score terms at the finest level's solution (for lm.pose_covariance): they
    sum to the gradient, ~0 at the optimum, and give a positive definite covariance."""
    from cloudvision_vps.server.engine import calibration

    pts, levels, T0, _ = _problem(dt=0.05, dr=2.0, seed=0)
    res = lm.align(pts, levels, T0, lm.LMOptions())
    assert res.success
    n = res.num_points
    assert res.scores.shape == (n, 6) and res.score_uv.shape == (n, 2)
    assert res.score_J.shape == (n, 2, 6)
    assert np.linalg.norm(res.scores.sum(0)) < 0.05 * np.abs(res.scores).sum()
    cov = lm.pose_covariance(res, calibration.COV_CELL_PX, 0.0, calibration.COV_COMMON_RATIO)
    assert cov is not None and np.all(np.linalg.eigvalsh(cov) > 0)


def test_optimizer_step_fallbacks():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    H = A @ A.T + np.eye(6)
    g = rng.normal(size=6)
    step = lm.optimizer_step(g, H, 0.0)
    np.testing.assert_allclose(H @ step, -g, atol=1e-9)
    # indefinite H: Cholesky fails, LU still solves the damped system
    Hi = H - 20 * np.eye(6)
    s2 = lm.optimizer_step(g, Hi, 0.0)
    np.testing.assert_allclose(Hi @ s2, -g, atol=1e-8)
    # singular H: least squares, finite
    Hs = np.zeros((6, 6))
    Hs[0, 0] = 1.0
    s3 = lm.optimizer_step(g, Hs, 0.0, eps=0.0)
    assert np.all(np.isfinite(s3)) and abs(s3[0] + g[0]) < 1e-9
    # non-finite input: zero step
    assert np.all(lm.optimizer_step(np.full(6, np.nan), H, 1.0) == 0)
    # damping shrinks the step
    assert np.linalg.norm(lm.optimizer_step(g, H, 10.0)) < np.linalg.norm(step)


def test_reject_path_increases_damping(monkeypatch):
    """A first step that raises the cost is rejected and retried with 10x damping."""
    pts, levels, T0, _ = _problem()
    calls = []
    real = lm.optimizer_step

    def spy(g, H, lam, eps=1e-9):
        calls.append(lam)
        if len(calls) == 1:
            return np.array([0.5, 0, 0, 0, 0, 0.5])  # a bad step: half a metre, 30 deg
        return real(g, H, lam, eps)

    monkeypatch.setattr(lm, "optimizer_step", spy)
    opts = lm.LMOptions(lambda_init=1e-2, max_iterations=3)
    res = lm.solve_level(pts, levels[0], T0, opts)
    assert calls[0] == pytest.approx(1e-2) and calls[1] == pytest.approx(1e-1)
    assert np.all(np.diff(res.history) <= 1e-12)


@pytest.mark.parametrize("case", ["empty", "behind", "nan"])
def test_degenerate_inputs_fail_cleanly(case):
    pts, levels, T0, _ = _problem()
    if case == "empty":
        pts = pts[:0]
        levels = [lm.Level(lv.ref_features[:0], lv.ref_conf[:0], lv.query_features,
                           lv.query_conf, lv.camera) for lv in levels]
        expected = "too_few_points"
    elif case == "behind":
        T0 = Pose.exp(np.array([0, 0, 0, 0, np.pi, 0])) @ T0  # turned around: all behind
        expected = "too_few_points"
    else:
        pts = pts.copy()
        pts[3] = np.nan
        expected = "nan"
    res = lm.align(pts, levels, T0, lm.LMOptions())
    assert not res.success and res.status == expected, res.status
    assert res.message


def test_divergence_is_detected():
    pts, levels, T0, _ = _problem(dt=0.05)
    res = lm.align(pts, levels, T0, lm.LMOptions(max_shift_m=1e-4))
    assert res.status == "diverged"


def test_level_validation():
    pts, levels, _, _ = _problem()
    lv = levels[0]
    with pytest.raises(ValueError, match="ref_features"):
        lm.Level(lv.ref_features[:, :2], lv.ref_conf, lv.query_features, lv.query_conf, lv.camera)
    with pytest.raises(ValueError, match="camera"):
        lm.Level(lv.ref_features, lv.ref_conf, lv.query_features, lv.query_conf, CAM)
    with pytest.raises(ValueError, match="loss"):
        lm.LMOptions(loss="nope")


@pytest.mark.parametrize("loss", ["squared", "cauchy"])
def test_agrees_with_scipy_least_squares(loss):
    """Same problem, same cost: scipy's trust-region solver and ours reach the same pose."""
    from scipy.optimize import least_squares

    pts, levels, T0, T_true = _problem(dt=0.01, dr=0.5, strides=(1,), n_points=300)
    level = levels[0]
    keep = np.ones(len(pts), bool)
    for T in (T0, T_true):  # keep points well inside the image so the residual set is fixed
        uv, ok = level.camera.project(T.transform(pts))
        keep &= ok & level.camera.in_image(uv, margin=12.0)
    pts = pts[keep]
    # unit weights: scipy applies its loss to the weighted residual, we weight the loss
    level = lm.Level(level.ref_features[keep], np.ones(keep.sum()), level.query_features,
                     level.query_conf, level.camera)
    if loss == "cauchy":  # one channel, so the per-point and per-residual losses coincide
        level = lm.Level(level.ref_features[:, :1], level.ref_conf,
                         np.ascontiguousarray(level.query_features[:1]), None, level.camera)
    else:
        level = lm.Level(level.ref_features, level.ref_conf, level.query_features, None,
                         level.camera)
    scale = 0.2
    opts = lm.LMOptions(loss=loss, loss_scale=scale, max_iterations=100, step_tol_m=1e-7,
                        step_tol_deg=1e-6, margin=2.0)
    ours = lm.solve_level(pts, level, T0, opts)
    assert ours.success

    sw = np.sqrt(level.ref_conf.astype(np.float64))

    def fun(xi):
        ev = lm.evaluate(pts, level, Pose.exp(xi) @ T0, opts, jacobians=True)
        assert ev.valid.all()
        return (ev.residuals * sw[:, None]).ravel()

    def jac(xi):
        ev = lm.evaluate(pts, level, Pose.exp(xi) @ T0, opts, jacobians=True)
        J = lm.residual_jacobian(ev) * sw[:, None, None]
        return J.reshape(-1, 6)  # left Jacobian ~ d/dxi for small xi

    ref = least_squares(fun, np.zeros(6), jac="2-point",
                        loss="linear" if loss == "squared" else "cauchy",
                        f_scale=scale, xtol=1e-12, ftol=1e-12)
    T_scipy = Pose.exp(ref.x) @ T0
    dt, dr = _errors(ours.T_cam_map, T_scipy)
    # central-difference feature gradients are not the exact derivative of the bilinear
    # interpolant, so the stationary points differ slightly; the costs agree closely
    assert dt < 1.5e-3 and dr < 0.06, (dt, dr)
    ours_cost_at_scipy = lm.evaluate(pts, level, T_scipy, opts).cost
    assert ours.cost <= 1.01 * ours_cost_at_scipy
    assert jac(np.zeros(6)).shape == (fun(np.zeros(6)).size, 6)
