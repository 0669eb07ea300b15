"""Stage units: retrieval, selection, reference sampling, sparse init, verification, config."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.server.engine import EngineConfig, lm, retrieve, select, verify
from cloudvision_vps.server.engine.extract import reference_samples, spread_subsample
from cloudvision_vps.server.engine.init import SparseInitializer, depth_buffer
from cloudvision_vps.server.engine.networks import DenseFeatures
from cloudvision_vps.server.engine.factory import build_stages

from synthetic import RoomScene, look_at, orbit_poses, perturb, scored_result, simple_features

CAM = Camera.pinhole(240, 180, 180.0, 180.0, 119.5, 89.5)


def _unit(rng, n, d):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_flat_retrieval_is_exact_cosine():
    rng = np.random.default_rng(0)
    db = _unit(rng, 50, 32)
    index = retrieve.build_index(db)
    q = db[7] + 0.05 * rng.normal(size=32).astype(np.float32)
    ids, sims = retrieve.search(index, q, 3)
    assert ids[0] == 7 and len(ids) == 3 and np.all(np.diff(sims) <= 0)
    expected = np.argsort(-(db @ (q / np.linalg.norm(q))))[:3]
    np.testing.assert_array_equal(ids, expected)
    ids, _ = retrieve.search(index, q, 100)  # k larger than the map
    assert len(ids) == 50
    with pytest.raises(ValueError, match="D="):
        retrieve.search(index, q[:5], 3)
    with pytest.raises(ValueError, match="index_type"):
        retrieve.build_index(db, "hnsw")


def test_ivfpq_index_and_small_map_fallback():
    rng = np.random.default_rng(1)
    db = _unit(rng, 2000, 32)
    index = retrieve.build_index(db, "ivfpq", nlist=16, pq_m=8)
    assert type(index).__name__ == "IndexIVFPQ"
    hits = sum(retrieve.search(index, db[i], 5)[0][0] == i for i in range(0, 2000, 100))
    assert hits >= 15  # approximate, but mostly right
    small = retrieve.build_index(db[:20], "ivfpq")
    assert type(small).__name__ == "IndexFlatIP"


def test_references_near_prior_distance_and_angle():
    poses = orbit_poses(8, radius=0.5)  # centres on a circle, looking outwards
    prior = perturb(poses[2], 0.05, 3.0, np.random.default_rng(0))
    ids = retrieve.references_near_prior(poses, prior, 3, 1.0, 30.0)
    assert ids[0] == 2
    assert all(abs(int(i) - 2) <= 1 for i in ids)  # neighbours face within 45 deg ... 
    assert len(retrieve.references_near_prior(poses, prior, 3, 1.0, 10.0)) == 1
    far = Pose(prior.R, prior.t + [10.0, 0, 0])
    assert len(retrieve.references_near_prior(poses, far, 3, 1.0, 90.0)) == 0


def test_spread_subsample_covers_the_image():
    rng = np.random.default_rng(0)
    # many points crowded in one corner, a few spread elsewhere
    crowd = rng.uniform(0, 20, (2000, 2))
    spread = rng.uniform(0, 240, (100, 2))
    uv = np.concatenate([crowd, spread])
    idx = spread_subsample(uv, (240, 180), 200, rng)
    assert len(idx) == 200 and len(np.unique(idx)) == 200
    assert np.sum(idx >= 2000) > 80  # the spread points are nearly all kept
    assert len(spread_subsample(uv[:50], (240, 180), 200, rng)) == 50


def _dense(image):
    feats, confs = simple_features(image, (1, 2, 4))
    cams = [CAM.scaled(f.shape[2] / CAM.width, f.shape[1] / CAM.height) for f in feats]
    return DenseFeatures(feats, confs, cams, (1, 2, 4))


def test_reference_samples_match_query_features_at_truth():
    scene = RoomScene(1)
    T = orbit_poses(4)[0]
    img, _ = scene.render(CAM, T)
    pts = scene.points(0.05)
    _, vis = CAM.project(T.inverse().transform(pts))
    rs = reference_samples(_dense(img), CAM, T, pts, np.flatnonzero(vis), 300,
                           np.random.default_rng(0))
    assert len(rs.point_ids) == 300 and rs.features[0].dtype == np.float16
    assert rs.confidence.shape == (300, 3)
    # the same image as query: residuals at the true pose are ~0 at every level
    lv = lm.Level(rs.features[2], rs.confidence[:, 2], _dense(img).features[2],
                  None, _dense(img).cameras[2])
    ev = lm.evaluate(pts[rs.point_ids].astype(np.float64), lv, T.inverse(), lm.LMOptions())
    assert ev.valid.mean() > 0.95 and np.median(ev.sq_norms[ev.valid]) < 1e-5


def test_selection_dedupes_in_rank_order_and_caps():
    class PM:  # the fields select.gather reads
        points = np.arange(30, dtype=np.float32).reshape(10, 3)
        ref_indptr = np.array([0, 4, 8])
        ref_point_ids = np.array([0, 1, 2, 3, 2, 3, 4, 5], dtype=np.int32)
        ref_features = [np.arange(8, dtype=np.float16)[:, None]]
        ref_conf = np.ones((8, 1), np.float16)

    sel = select.gather(PM, [1, 0])  # image 1 ranked first
    assert sorted(sel.point_ids.tolist()) == [0, 1, 2, 3, 4, 5]
    by_id = dict(zip(sel.point_ids.tolist(), sel.source.tolist()))
    assert by_id[2] == 1 and by_id[3] == 1 and by_id[0] == 0
    feats = dict(zip(sel.point_ids.tolist(), sel.features[0][:, 0].tolist()))
    assert feats[2] == 4.0  # row 4: image 1's sample of point 2


def test_select_for_query_keeps_visible_points():
    rng = np.random.default_rng(0)
    T = look_at([0, 0, 0], [0, 0, 1], up=(0, -1, 0))  # optical axis = +z map
    front = np.column_stack([rng.uniform(-1, 1, 300), rng.uniform(-0.7, 0.7, 300), np.full(300, 2.0)])
    behind = front * [1, 1, -1]
    xyz = np.concatenate([front, behind])
    n = len(xyz)
    sel = select.Selection(np.arange(n), xyz, [np.zeros((n, 2), np.float16)],
                           np.ones((n, 1), np.float32), np.zeros(n, np.int64))
    out = select.select_for_query(sel, CAM, T.inverse(), 100, rng)
    assert len(out) == 100 and np.all(out.point_ids < 300)


def test_depth_buffer_takes_the_nearest_point():
    T = look_at([0, 0, 0], [0, 0, 1], up=(0, -1, 0))
    pts = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 3.0], [0.5, 0.0, 4.0]])
    zb = depth_buffer(pts, CAM, T, cell=4)
    u, v = CAM.project(T.inverse().transform(pts[:1]))[0][0]
    assert zb[int((v + 0.5) // 4), int((u + 0.5) // 4)] == pytest.approx(2.0)
    assert np.isinf(zb).mean() > 0.9


@pytest.mark.parametrize("kind, dt_m, dr_deg", [("sift", 0.3, 20.0), ("orb", 0.1, 5.0)])
def test_pnp_recovers_a_wide_offset(kind, dt_m, dr_deg):
    """SIFT from 30 cm / 20 deg; ORB (weaker on this smooth texture) from 10 cm / 5 deg."""
    scene = RoomScene(2)
    T_ref = orbit_poses(6)[1]
    T_q = perturb(T_ref, dt_m, dr_deg, np.random.default_rng(4))
    img_ref, _ = scene.render(CAM, T_ref)
    img_q, _ = scene.render(CAM, T_q)
    pts = scene.points(0.02)
    _, vis = CAM.project(T_ref.inverse().transform(pts))
    init = SparseInitializer(kind, 1500, max_side=None)
    ref = init.prepare(img_ref, CAM, T_ref, pts[vis])
    assert len(ref.xyz) > 50
    res = init.estimate(init.detect(img_q), CAM, ref)
    dt, dr = res.T_cam_map.inverse().distance(T_q)
    assert dt < 0.05 and dr < 2.0, (dt, dr)
    # no matches at all: None, not an exception
    blank = np.full_like(img_q, 128)
    assert init.estimate(init.detect(blank), CAM, ref) is None


def test_verifier_prefers_support_and_rejects_weak_results():
    v = verify.Verifier(min_support=0.2, min_confidence=0.0)
    good = scored_result(Pose.identity(), cost=10.0)
    other = scored_result(Pose.exp(np.array([1.0, 0, 0, 0, 0, 0])), cost=5.0)
    failed = lm.AlignResult(Pose.identity(), "diverged", "moved", np.inf, 5, 0, np.eye(6), 0.01)
    hs = [verify.Hypothesis(s, Pose.identity()) for s in ("a", "b", "c")]
    out = v(hs, [good, other, failed], [0.8, 0.1, 0.0])
    assert out.localized and out.best == 0 and 0.0 <= out.confidence <= 1.0
    np.testing.assert_allclose(out.covariance, out.covariance.T)
    assert np.all(np.linalg.eigvalsh(out.covariance) > 0)
    weak = v(hs[:2], [good, other], [0.1, 0.05])
    assert not weak.localized and "support" in weak.message
    none = v(hs[2:], [failed], [0.0])
    assert not none.localized and "diverged" in none.message
    singular = lm.AlignResult(Pose.identity(), "converged", "", 1.0, 5, 500, np.zeros((6, 6)), 0.01,
                              (), good.scores, good.score_uv, good.score_J)
    assert not v(hs[:1], [singular], [0.9]).localized
    unscored = lm.AlignResult(Pose.identity(), "converged", "", 1.0, 5, 500, good.H, 0.01)
    assert not v(hs[:1], [unscored], [0.9]).localized  # no covariance: not a pose to report


def test_covariance_moves_to_the_map_frame():
    """Sampled left perturbations of T_cam_map, pushed through the inverse, have the
    covariance the formula predicts for the left perturbation of T_map_cam."""
    rng = np.random.default_rng(0)
    T_cam_map = Pose.exp(np.array([0.3, -0.2, 1.0, 0.2, 0.5, -0.1]))
    A = rng.normal(size=(6, 6))
    H = A @ A.T + 6 * np.eye(6)
    cov = verify.covariance_map_cam(np.linalg.inv(H * 1e4), T_cam_map)
    L = np.linalg.cholesky(np.linalg.inv(H * 1e4))
    T0 = T_cam_map.inverse()
    eps = [((Pose.exp(L @ rng.normal(size=6)) @ T_cam_map).inverse() @ T0.inverse()).log()
           for _ in range(4000)]
    emp = np.cov(np.array(eps).T)
    np.testing.assert_allclose(emp, cov, atol=0.1 * np.abs(cov).max())
    assert verify.covariance_map_cam(None, T_cam_map) is None


def test_config_factory_and_validation():
    cfg = EngineConfig.from_dict({"min_confidence": 0.9, "use_sparse_init": False})
    st = build_stages(cfg)
    assert st.verifier.min_confidence == 0.9 and st.lm_options == lm.LMOptions()
    assert st.initializer is None
    assert build_stages(EngineConfig()).initializer.kind == "sift"
    with pytest.raises(ValueError, match="max_points"):
        EngineConfig(max_points=0)
    with pytest.raises(ValueError, match="valid"):
        EngineConfig().replace(bogus=1)
    with pytest.raises(ValueError, match="unknown engine option"):  # a constant now (issue #14)
        EngineConfig(levels=[2, 1])


def test_import_is_light():
    """Importing the engine (even the orchestrator) loads no heavy library."""
    import subprocess
    import sys

    code = ("import sys; from cloudvision_vps.server.engine import Localizer, EngineConfig; "
            "print(sorted(m for m in ('onnxruntime', 'faiss', 'cv2', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_prior_validation():
    from cloudvision_vps.server.engine import Prior

    p = Prior(Pose.identity(), covariance=np.diag([0.01] * 3 + [np.radians(2.0) ** 2] * 3))
    assert p.sigma_t_m == pytest.approx(0.1) and p.sigma_r_deg == pytest.approx(2.0)
    with pytest.raises(ValueError, match="covariance"):
        Prior(Pose.identity(), covariance=np.eye(3))
    with pytest.raises(ValueError, match="Pose"):
        Prior(np.eye(4))
