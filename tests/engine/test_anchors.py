"""Keypoint anchors in the dense LM: their cost, gradient and Hessian against finite
differences, the Cauchy loss, invalid projections, validation, and how ``align`` uses them.

Convention (shared with ``lm.normal_equations``): ``g`` and ``H`` are half the gradient and
half the Gauss-Newton Hessian of the cost, so ``-H^-1 g`` is the Gauss-Newton step.
"""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.server.engine import lm

from synthetic import perturb
from test_lm import _errors, _problem

CAM = Camera.pinhole(640, 480, 500.0, 500.0, 319.5, 239.5)
OPENCV = Camera("OPENCV", 640, 480, [500.0, 510.0, 320.0, 240.0, -0.2, 0.05, 1e-3, -5e-4])
FISHEYE = Camera("OPENCV_FISHEYE", 640, 480, [420.0, 420.0, 320.0, 240.0, 0.05, -0.02, 0.01, 0.0])
T_TRUE = Pose.exp(np.array([0.05, -0.02, 0.1, 0.02, -0.03, 0.01]))  # T_cam_map


def _scene(camera=CAM, n=40, seed=0, T_cam_map=T_TRUE):
    """Map points in front of ``T_cam_map`` inside the image, and their exact pixels."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(2.0, 6.0, n)
    uv = np.c_[rng.uniform(40, camera.width - 40, n), rng.uniform(40, camera.height - 40, n)]
    rays = camera.unproject(uv)
    pts = T_cam_map.inverse().transform(rays * z[:, None])
    uv_exact, ok = camera.project(T_cam_map.transform(pts))
    assert ok.all()
    return pts, uv_exact


def _fd_gradient(anchors: lm.Anchors, T: Pose, eps: float = 1e-6) -> np.ndarray:
    fd = np.zeros(6)
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        cp = anchors.terms(Pose.exp(d) @ T, False)[0]
        cm = anchors.terms(Pose.exp(-d) @ T, False)[0]
        fd[k] = (cp - cm) / (2 * eps)
    return fd


def _fd_projection_jacobian(camera: Camera, pts: np.ndarray, T: Pose, eps: float = 1e-6):
    J = np.zeros((len(pts), 2, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        up, _ = camera.project((Pose.exp(d) @ T).transform(pts))
        um, _ = camera.project((Pose.exp(-d) @ T).transform(pts))
        J[:, :, k] = (up - um) / (2 * eps)
    return J


# --------------------------------------------------------------------------- terms
@pytest.mark.parametrize("camera", [CAM, OPENCV, FISHEYE], ids=["pinhole", "opencv", "fisheye"])
def test_gradient_and_hessian_match_finite_differences(camera):
    rng = np.random.default_rng(1)
    pts, uv = _scene(camera)
    uv_obs = uv + rng.normal(0.0, 3.0, uv.shape)  # errors across the Cauchy knee (s = 2 px)
    anchors = lm.Anchors(pts, uv_obs, camera, weight=0.3, scale_px=2.0)
    T = Pose.exp(np.array([0.01, 0.005, -0.01, 0.003, -0.002, 0.004])) @ T_TRUE
    cost, g, H = anchors.terms(T, True)
    assert cost > 0 and g.shape == (6,) and H.shape == (6, 6)
    fd = _fd_gradient(anchors, T)
    np.testing.assert_allclose(g, 0.5 * fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())

    # H = sum_i w_i J_i^T J_i with the IRLS weights w_i = weight / (1 + |e_i|^2 / s^2)
    J = _fd_projection_jacobian(camera, pts, T)
    uv_T, _ = camera.project(T.transform(pts))
    e = uv_T - uv_obs
    w = 0.3 / (1.0 + np.sum(e * e, 1) / 4.0)
    H_ref = np.einsum("n,nci,ncj->ij", w, J, J)
    np.testing.assert_allclose(H, H_ref, rtol=1e-5, atol=1e-6 * np.abs(H_ref).max())
    np.testing.assert_allclose(H, H.T, atol=1e-12 * np.abs(H).max())
    ev = np.linalg.eigvalsh(H)
    assert ev.min() > 0, ev  # 40 points in general position constrain all six dof


def test_zero_at_the_exact_pose():
    pts, uv = _scene(OPENCV)
    cost, g, H = lm.Anchors(pts, uv, OPENCV).terms(T_TRUE, True)
    assert cost == pytest.approx(0.0, abs=1e-18)
    np.testing.assert_allclose(g, 0.0, atol=1e-9)
    assert np.linalg.eigvalsh(H).min() > 0


def test_gauss_newton_step_from_the_anchors_recovers_the_pose():
    """g and H share their scale: one undamped step from 1 cm / 0.5 deg lands on the truth."""
    pts, uv = _scene()
    anchors = lm.Anchors(pts, uv, CAM)
    T = Pose.exp(np.array([0.006, -0.008, 0.0, 0.0, 0.005, -0.006])) @ T_TRUE
    _, g, H = anchors.terms(T, True)
    T1 = Pose.exp(lm.optimizer_step(g, H, 0.0)) @ T
    dt, dr = _errors(T1, T_TRUE)
    dt0, dr0 = _errors(T, T_TRUE)
    assert dt < 0.05 * dt0 and dr < 0.05 * dr0, (dt, dr, dt0, dr0)


def test_cauchy_outlier_is_bounded():
    pts, uv = _scene(n=1)
    weight, s = 0.1, 2.0
    far = lm.Anchors(pts, uv + [100.0, 0.0], CAM, weight=weight, scale_px=s)
    cost, g, _ = far.terms(T_TRUE, True)
    bound = weight * s * s * np.log(1.0 + 100.0**2 / s**2)
    assert cost == pytest.approx(bound, rel=1e-9)
    assert cost < bound + 1e-9 and cost < 1e-2 * weight * 100.0**2  # far below quadratic
    # the pull (gradient per unit of error direction) of a 100 px outlier is weaker
    # than that of a 2 px inlier
    near = lm.Anchors(pts, uv + [2.0, 0.0], CAM, weight=weight, scale_px=s)
    _, g_near, _ = near.terms(T_TRUE, True)
    assert np.linalg.norm(g) < 0.1 * np.linalg.norm(g_near)


@pytest.mark.parametrize("where", ["behind", "outside"])
def test_invalid_projection_costs_a_constant_without_gradient(where):
    pts, uv = _scene(n=20)
    p_cam = T_TRUE.transform(pts[:1])
    if where == "behind":
        bad = p_cam * [1.0, 1.0, -1.0]
    else:  # in front, 3x beyond the right border
        bad = p_cam + [3.0 * p_cam[0, 2] * CAM.width / CAM.params[0], 0.0, 0.0]
    bad_map = T_TRUE.inverse().transform(bad)
    _, ok = CAM.project(bad)
    assert not ok.any()
    weight, s = 0.1, 2.0
    good = lm.Anchors(pts, uv + 1.5, CAM, weight=weight, scale_px=s)
    both = lm.Anchors(np.r_[pts, bad_map], np.r_[uv + 1.5, [[320.0, 240.0]]], CAM,
                      weight=weight, scale_px=s)
    c0, g0, H0 = good.terms(T_TRUE, True)
    c1, g1, H1 = both.terms(T_TRUE, True)
    assert c1 - c0 == pytest.approx(weight * s * s * np.log1p(1e4), rel=1e-9)
    np.testing.assert_array_equal(g1, g0)
    np.testing.assert_array_equal(H1, H0)
    # alone: constant cost, nothing pulls
    only = lm.Anchors(bad_map, [[320.0, 240.0]], CAM, weight=weight, scale_px=s)
    c, g, H = only.terms(T_TRUE, True)
    assert np.all(g == 0) and np.all(H == 0) and np.isfinite(c)
    assert only.terms(Pose.exp(np.full(6, 1e-3)) @ T_TRUE, False)[0] == c


def test_no_anchors_and_zero_weight_cost_nothing():
    empty = lm.Anchors(np.zeros((0, 3)), np.zeros((0, 2)), CAM)
    c, g, H = empty.terms(T_TRUE, True)
    assert c == 0.0 and np.all(g == 0) and np.all(H == 0) and g.shape == (6,) and H.shape == (6, 6)
    assert empty.terms(T_TRUE, False) == (0.0, None, None)
    pts, uv = _scene()
    c, g, H = lm.Anchors(pts, uv + 5.0, CAM, weight=0.0).terms(T_TRUE, True)
    assert c == 0.0 and np.all(g == 0) and np.all(H == 0)


def test_validation():
    pts, uv = _scene(n=5)
    lm.Anchors(pts.tolist(), uv.tolist(), CAM)  # lists are accepted and stored as float64
    for p, u in [(pts[:, :2], uv), (pts, uv[:, :1]), (pts, uv[:4]), (pts[0], uv[0]),
                 (pts[None], uv)]:
        with pytest.raises(ValueError, match="Anchors"):
            lm.Anchors(p, u, CAM)
    for kw in [dict(weight=-0.1), dict(scale_px=0.0), dict(scale_px=-1.0),
               dict(weight=float("nan")), dict(scale_px=float("nan"))]:
        with pytest.raises(ValueError, match="Anchors"):
            lm.Anchors(pts, uv, CAM, **kw)
    a = lm.Anchors(pts.astype(np.float32), uv.astype(np.float32), CAM)
    assert a.points.dtype == np.float64 and a.uv.dtype == np.float64


# --------------------------------------------------------------------------- in the solver
def _flat_levels(pts: np.ndarray, strides=(1,)):
    """Levels (coarsest first) whose features are constant: the dense term has no gradient."""
    levels = []
    for s in sorted(strides, reverse=True):
        cam = CAM.scaled(1.0 / s)
        q = np.zeros((2, cam.height, cam.width), np.float32)
        q[0] = 1.0
        ref = np.tile(np.array([[1.0, 0.0]], np.float32), (len(pts), 1))
        levels.append(lm.Level(ref, np.full(len(pts), 0.9), q, None, cam))
    return levels


def _flat_problem(strides=(1,), seed=0):
    pts, uv = _scene(n=60, seed=seed)
    T_map_cam0 = perturb(T_TRUE.inverse(), 0.03, 1.0, np.random.default_rng(seed))
    return pts, uv, _flat_levels(pts, strides), T_map_cam0.inverse()


TIGHT = lm.LMOptions(step_tol_m=1e-6, step_tol_deg=1e-5)


def test_flat_dense_problem_is_held_by_the_anchors():
    """One level (anchors used on it): from 3 cm / 1 deg off to the truth; without anchors
    the flat features leave the pose where it started."""
    pts, uv, levels, T0 = _flat_problem()
    anchors = lm.Anchors(pts[::3], uv[::3], CAM)
    dt0, dr0 = _errors(T0, T_TRUE)
    assert dt0 > 0.02 and dr0 > 0.5
    res = lm.align(pts, levels, T0, TIGHT, anchors=anchors)
    assert res.success, res.message
    dt, dr = _errors(res.T_cam_map, T_TRUE)
    assert dt < 1e-3 and dr < 0.01, (dt, dr)
    assert np.all(np.diff(res.history) <= 1e-12) and res.history[-1] < 1e-6 * res.history[0]
    plain = lm.align(pts, levels, T0, TIGHT)
    assert _errors(plain.T_cam_map, T0)[0] < 1e-9


def test_anchor_pixels_are_in_the_full_resolution_camera():
    """On a half-resolution level the anchors keep their own (full-resolution) camera."""
    pts, uv, levels, T0 = _flat_problem(strides=(2,))
    assert levels[0].camera.width == CAM.width // 2
    res = lm.align(pts, levels, T0, TIGHT, anchors=lm.Anchors(pts[::3], uv[::3], CAM))
    dt, dr = _errors(res.T_cam_map, T_TRUE)
    assert res.success and dt < 1e-3 and dr < 0.01, (dt, dr)


def test_finest_level_runs_without_anchors(monkeypatch):
    pts, uv, levels, T0 = _flat_problem(strides=(1, 2, 4))
    anchors = lm.Anchors(pts[::3], uv[::3], CAM)
    seen = []
    real = lm.solve_level

    def spy(points, level, T_init, opts, T_origin=None, anchors=None):
        seen.append((level.camera.width, anchors))
        return real(points, level, T_init, opts, T_origin=T_origin, anchors=anchors)

    monkeypatch.setattr(lm, "solve_level", spy)
    res = lm.align(pts, levels, T0, TIGHT, anchors=anchors)
    assert [w for w, _ in seen] == [160, 320, 640]
    assert seen[0][1] is anchors and seen[1][1] is anchors and seen[2][1] is None
    # the coarse levels reach the truth; the flat finest level, anchor-free, keeps it
    dt, dr = _errors(res.T_cam_map, T_TRUE)
    assert res.success and dt < 1e-3 and dr < 0.01, (dt, dr)
    # the finest level's cost is the dense one alone (zero on flat features)
    assert res.cost == pytest.approx(0.0, abs=1e-9)

    seen.clear()
    lm.align(pts, levels[:1], T0, TIGHT, anchors=anchors)
    assert len(seen) == 1 and seen[0][1] is anchors  # a single level is the only one


def test_solve_level_adds_the_anchor_cost():
    pts, uv, levels, T0 = _flat_problem()
    anchors = lm.Anchors(pts, uv + 0.7, CAM)
    res = lm.solve_level(pts, levels[0], T0, lm.LMOptions(max_iterations=1), anchors=anchors)
    dense = lm.evaluate(pts, levels[0], res.T_cam_map, lm.LMOptions()).cost
    assert res.history[0] == pytest.approx(
        lm.evaluate(pts, levels[0], T0, lm.LMOptions()).cost + anchors.terms(T0, False)[0])
    assert res.cost == pytest.approx(dense + anchors.terms(res.T_cam_map, False)[0])
    assert res.history[-1] < res.history[0]


def test_a_step_that_raises_the_anchor_cost_is_rejected(monkeypatch):
    """On flat features only the anchors tell a bad step: it must be rejected (damping x10)."""
    pts, uv, levels, T0 = _flat_problem()
    anchors = lm.Anchors(pts, uv, CAM)
    calls = []
    real = lm.optimizer_step

    def spy(g, H, lam, eps=1e-9):
        calls.append(lam)
        if len(calls) == 1:
            return np.array([0.05, 0.0, 0.0, 0.0, 0.02, 0.0])  # 5 cm, 1.1 deg the wrong way
        return real(g, H, lam, eps)

    monkeypatch.setattr(lm, "optimizer_step", spy)
    res = lm.solve_level(pts, levels[0], T0, lm.LMOptions(lambda_init=1e-2, max_iterations=3),
                         anchors=anchors)
    assert calls[:2] == [pytest.approx(1e-2), pytest.approx(1e-1)]
    assert np.all(np.diff(res.history) <= 1e-12)


def test_pure_dense_result_unchanged_without_anchors():
    """anchors=None, no anchors at all, or weight-0 anchors: the same pose, bit for bit,
    and the coarse-to-fine result of test_lm still reaches the truth."""
    pts, levels, T0, T_true = _problem(dt=0.08, dr=3.0, seed=1, n_points=300)
    opts = lm.LMOptions()
    base = lm.align(pts, levels, T0, opts)
    cam = levels[-1].camera
    uv, _ = cam.project(T_true.transform(pts[:30]))
    empty = lm.Anchors(np.zeros((0, 3)), np.zeros((0, 2)), cam)
    unweighted = lm.Anchors(pts[:30], uv + 50.0, cam, weight=0.0)
    for anchors in (None, empty, unweighted):
        v = lm.align(pts, levels, T0, opts, anchors=anchors)
        np.testing.assert_array_equal(v.T_cam_map.matrix(), base.T_cam_map.matrix())
        assert v.iterations == base.iterations and v.cost == base.cost
        np.testing.assert_array_equal(v.H, base.H)
    assert base.success
    dt, dr = _errors(base.T_cam_map, T_true)
    assert dt < 0.005 and dr < 0.1, (dt, dr)
