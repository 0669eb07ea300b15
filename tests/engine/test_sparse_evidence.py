"""Keypoint evidence: place groups for pooled PnP, QueryMatches (pooled PnP, inliers),
the verdict's keypoint-inlier rules and the config keys that drive them."""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.server.engine import EngineConfig, lm, retrieve, verify
from cloudvision_vps.server.engine.hypotheses import distinct_places, place_group
from cloudvision_vps.server.engine.init import Keypoints3D, QueryMatches, SparseInitializer

from synthetic import look_at, perturb, scored_result

CAM = Camera.pinhole(240, 180, 180.0, 180.0, 119.5, 89.5)
CAM_DISTORTED = Camera("OPENCV", 240, 180, [180.0, 180.0, 119.5, 89.5, -0.2, 0.05, 0.001, -0.001])

FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])   # optical axis = map +x
BACKWARD = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical axis = map -x


# ---------------------------------------------------------------------------- place groups
def _line(n: int = 41, step: float = 0.1) -> list[Pose]:
    """Cameras along map x every ``step`` m facing +x, every 4th (k % 4 == 3) facing -x."""
    return [Pose(BACKWARD if k % 4 == 3 else FORWARD, np.array([step * k, 0.0, 1.0]))
            for k in range(n)]


def test_distinct_places_keeps_rank_order_spacing_and_limit():
    db = _line()
    ranked = [5, 6, 30, 7, 12, 31, 40, 4]   # x = 0.5, 0.6, 3.0, 0.7, 1.2, 3.1, 4.0, 0.4
    assert distinct_places(db, ranked, 0.45, 10) == [5, 30, 12, 40]
    assert distinct_places(db, ranked, 0.45, 3) == [5, 30, 12]
    assert distinct_places(db, ranked, 0.05, 4) == [5, 6, 30, 7]   # nothing is that close
    assert distinct_places(db, ranked, 10.0, 5) == [5]             # one place
    assert distinct_places(retrieve.CameraCentres.from_poses(db), ranked, 0.45, 10) == [5, 30, 12, 40]
    assert distinct_places(db, [], 0.45, 3) == []


def test_place_group_radius_angle_spacing_and_size():
    db = _line()
    centres = np.array([T.t for T in db])
    centre, axis = db[20].t, FORWARD[:, 2]                    # x = 2.0 looking along +x
    everyone = place_group(db, centre, axis, 0.55, 30.0, 0.05, 100)
    # within 0.55 m (x in [1.5, 2.5]) and facing +x: 16, 17, 18, 20, 21, 22, 24, 25
    assert sorted(everyone) == [16, 17, 18, 20, 21, 22, 24, 25]
    assert everyone[0] == 20
    d = np.linalg.norm(centres[everyone] - centre, axis=1)
    assert np.all(np.diff(d) >= -1e-9)                        # nearest first
    # any direction: the ones facing away (15, 19, 23) join
    assert sorted(place_group(db, centre, axis, 0.55, 180.0, 0.05, 100)) == list(range(15, 26))
    # spaced at least 0.25 m: 20, then 17 (0.3 m), then 24 (0.4 m); 16 / 25 are 0.1 m from those
    spaced = place_group(db, centre, axis, 0.55, 30.0, 0.25, 100)
    assert spaced == [20, 17, 24]
    gaps = np.linalg.norm(centres[spaced][:, None] - centres[spaced][None], axis=2)
    assert gaps[~np.eye(len(spaced), dtype=bool)].min() >= 0.25
    assert place_group(db, centre, axis, 0.55, 30.0, 0.25, 2) == [20, 17]
    assert place_group(db, centre, -axis, 0.55, 30.0, 0.05, 100) == [19, 23, 15]
    assert place_group(db, centre + [0.0, 5.0, 0.0], axis, 0.55, 30.0, 0.05, 100) == []


# ---------------------------------------------------------------------------- QueryMatches
class _GivenKeypoints(SparseInitializer):
    """A SIFT initializer whose ``detect`` returns fixed keypoints (and counts its calls)."""

    def __init__(self, uv: np.ndarray, desc: np.ndarray, **kw):
        super().__init__("sift", **kw)
        self._given = (uv, desc)
        self.detections = 0

    def detect(self, image):
        self.detections += 1
        return self._given


def _unit(rng, n, d=128):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


class _Problem:
    """A query at ``T_map_cam`` seeing 26 map points, three database images A, B, C with 10 of
    them each (A: 0-9, B: 8-17, C: 16-25: two shared per neighbour, 26 distinct keypoints in
    30 matches) plus 3 wrong matches each (distractor keypoints with random map points), and
    5 query keypoints matched nowhere. Exact projections, unique random descriptors."""

    N, IDS = 26, (0, 1, 2)

    def __init__(self, camera: Camera, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.camera = camera
        self.T_map_cam = look_at([0.3, -0.2, 1.2], [0.5, 3.0, 1.0])
        p_cam = []
        while len(p_cam) < self.N:          # points 2-4 m deep, well inside the image
            z = rng.uniform(2.0, 4.0)
            p = np.array([rng.uniform(-0.55, 0.55) * z, rng.uniform(-0.4, 0.4) * z, z])
            uv, ok = camera.project(p[None])
            if ok[0] and camera.in_image(uv, 10.0)[0]:
                p_cam.append(p)
        p_cam = np.array(p_cam)
        xyz = self.T_map_cam.transform(p_cam)
        uv_pts, _ = camera.project(p_cam)
        desc_pts = _unit(rng, self.N)
        n_wrong, n_free = 9, 5
        uv_wrong = rng.uniform([10, 10], [230, 170], (n_wrong + n_free, 2))
        desc_wrong = _unit(rng, n_wrong + n_free)
        xyz_wrong = self.T_map_cam.transform(
            np.column_stack([rng.uniform(-1, 1, n_wrong), rng.uniform(-1, 1, n_wrong),
                             rng.uniform(1.5, 5.0, n_wrong)]))
        # query keypoints in a shuffled order: keypoint index != point index
        uv_all = np.concatenate([uv_pts, uv_wrong])
        desc_all = np.concatenate([desc_pts, desc_wrong])
        order = rng.permutation(len(uv_all))
        self.kp_of_point = np.argsort(order)[: self.N]        # query index of point j
        noisy = desc_all[order] + 0.01 * rng.normal(size=desc_all.shape).astype(np.float32)
        self.uv, self.desc = uv_all[order], noisy.astype(np.float32)
        self.points = [np.arange(0, 10), np.arange(8, 18), np.arange(16, 26)]
        self.refs = {}
        for i, pts in zip(self.IDS, self.points):
            w = np.arange(3 * i, 3 * i + 3)
            self.refs[i] = Keypoints3D(
                np.concatenate([xyz[pts], xyz_wrong[w]]).astype(np.float32),
                np.concatenate([desc_pts[pts], desc_wrong[w]]))
        self.calls: Counter = Counter()

    def keypoints_of(self, i: int) -> Keypoints3D:
        self.calls[i] += 1
        return self.refs[i]

    def query(self, **kw) -> QueryMatches:
        init = _GivenKeypoints(self.uv, self.desc, **{"min_inliers": 12, **kw})
        return QueryMatches(init, np.zeros((4, 4, 3), np.uint8), self.keypoints_of)

    @property
    def T_cam_map(self) -> Pose:
        return self.T_map_cam.inverse()


@pytest.mark.parametrize("camera", [CAM, CAM_DISTORTED], ids=["pinhole", "opencv"])
def test_pooled_pnp_recovers_a_pose_no_single_image_gives(camera):
    prob = _Problem(camera)
    qm = prob.query()
    assert qm.init.detections == 0                       # keypoints only on first use
    for i in prob.IDS:
        xyz, uv, kq = qm.matches(i)
        assert len(xyz) == 13                            # 10 right + 3 wrong
        np.testing.assert_array_equal(uv, prob.uv[kq])
        right = np.isin(kq, prob.kp_of_point[prob.points[i]])
        assert right.sum() == 10
        assert qm.pnp([i], camera) is None               # 10 inliers < min_inliers 12
    res = qm.pnp(list(prob.IDS), camera)
    assert res is not None
    assert res.num_matches == 39 and res.num_inliers == 30
    dt, dr = res.T_cam_map.inverse().distance(prob.T_map_cam)
    assert dt < 1e-3 and dr < 0.01, (dt, dr)
    assert qm.pnp([], camera) is None
    assert qm.init.detections == 1
    assert prob.calls == Counter({0: 1, 1: 1, 2: 1})     # matches cached per image


def test_inliers_count_distinct_keypoints_of_the_images_matched():
    prob = _Problem(CAM)
    qm = prob.query()
    T = prob.T_cam_map
    assert qm.inliers(CAM, T, 4.0) == 0                  # nothing matched yet
    qm.matches(0)
    assert qm.inliers(CAM, T, 4.0) == 10                 # only A so far
    assert qm.inliers(CAM, T, 4.0, ids=[0, 1]) == 18     # 20 matches, 2 keypoints shared
    assert qm.inliers(CAM, T, 4.0, ids=[2]) == 10
    assert qm.inliers(CAM, T, 4.0) == 26                 # every image matched by now
    shifted = Pose(np.eye(3), np.array([1.0, 0.0, 0.0])) @ T    # 1 m sideways: 45-90 px off
    assert qm.inliers(CAM, shifted, 4.0) == 0
    nudged = Pose(np.eye(3), np.array([0.02, 0.0, 0.0])) @ T    # 2 cm: 0.9-1.8 px off
    assert qm.inliers(CAM, nudged, 4.0) == 26
    assert qm.inliers(CAM, nudged, 0.5) < 26
    assert prob.calls == Counter({0: 1, 1: 1, 2: 1})


def test_initializer_pnp_needs_enough_matches():
    prob = _Problem(CAM)
    init = SparseInitializer("sift", min_inliers=12)
    assert init.pnp(np.zeros((0, 3)), np.zeros((0, 2)), CAM) is None
    obj = np.concatenate([np.asarray(prob.refs[i].xyz[:10], np.float64) for i in prob.IDS])
    img = np.concatenate([prob.uv[prob.kp_of_point[p]] for p in prob.points])
    res = init.pnp(obj, img, CAM)
    assert res is not None and res.num_inliers == 30 and res.num_matches == 30
    assert res.T_cam_map.inverse().distance(prob.T_map_cam)[0] < 1e-3
    assert init.pnp(obj[:11], img[:11], CAM) is None


# ---------------------------------------------------------------------------- verdict


def _result(x_m: float, cost: float = 1.0, status: str = "converged") -> lm.AlignResult:
    return scored_result(Pose(np.eye(3), np.array([x_m, 0.0, 0.0])), status, cost)


def _verifier() -> verify.Verifier:
    """The support and keypoint gates alone (min_confidence 0: the calibrated confidence
    has its own tests in test_confidence.py)."""
    return verify.Verifier(min_support=0.3, min_confidence=0.0, sparse_fraction=0.3,
                           sparse_min_inliers=8, sparse_accept=20, sparse_min_support=0.1)


def _hyps(n: int) -> list[verify.Hypothesis]:
    return [verify.Hypothesis(f"h{k}", Pose.identity()) for k in range(n)]


def test_keypoints_exclude_a_pose_they_contradict():
    v = _verifier()
    res = [_result(0.0), _result(1.0), _result(2.0)]
    out = v(_hyps(3), res, [0.8, 0.5, 0.4], sparse=[0, 40, 30])
    assert out.localized and out.best == 1
    np.testing.assert_allclose(out.T_map_cam.matrix(), res[1].T_cam_map.inverse().matrix())
    # 13 >= 0.3 x 40: still in, and its support wins
    assert v(_hyps(3), res, [0.8, 0.5, 0.4], sparse=[13, 40, 30]).best == 0
    assert v(_hyps(3), res, [0.8, 0.5, 0.4], sparse=[11, 40, 30]).best == 1
    # too few keypoint inliers anywhere (most 7 < 8): no exclusion
    assert v(_hyps(3), res, [0.8, 0.5, 0.4], sparse=[0, 7, 3]).best == 0
    # a failed alignment's keypoints count for nothing
    failed = _result(1.0, np.inf, "diverged")
    out = v(_hyps(2), [_result(0.0), failed], [0.8, 0.0], sparse=[5, 100])
    assert out.localized and out.best == 0


def test_keypoints_accept_a_weakly_supported_pose():
    v = _verifier()
    one = [_result(0.0)]
    out = v(_hyps(1), one, [0.15], sparse=[25])
    assert out.localized and out.best == 0 and 0.0 <= out.confidence <= 1.0
    assert v(_hyps(1), one, [0.15], sparse=[20]).localized
    weak = v(_hyps(1), one, [0.15], sparse=[19])
    assert not weak.localized and "support" in weak.message
    assert not v(_hyps(1), one, [0.15], sparse=[10]).localized
    assert not v(_hyps(1), one, [0.05], sparse=[25]).localized     # support < 0.1
    assert not v(_hyps(1), one, [0.15]).localized                    # no keypoints
    assert not v(_hyps(1), one, [0.15], sparse=[0]).localized


def test_without_keypoints_the_verdict_is_the_dense_one():
    v = _verifier()
    res = [_result(0.0), _result(1.0), _result(2.0)]
    out = v(_hyps(3), res, [0.5, 0.7, 0.2])
    assert out.localized and out.best == 1
    same = v(_hyps(3), res, [0.5, 0.7, 0.2], sparse=[0, 0, 0])
    assert same.best == 1 and same.localized == out.localized
    # the confidence differs on purpose: keypoints that ran and found no inlier are evidence
    # against the pose, keypoints that did not run are none (the dense-only model)
    assert same.confidence < out.confidence
    low = v(_hyps(2), res[:2], [0.25, 0.2])
    assert not low.localized and low.best == 0 and "support" in low.message
    assert v(_hyps(1), res[:1], [0.31]).localized


# ---------------------------------------------------------------------------- config
def test_config_checks_the_pooling_keys():
    assert EngineConfig(deep_references=0).deep_references == 0
    with pytest.raises(ValueError, match="deep_references"):
        EngineConfig(deep_references=-1)
    with pytest.raises(ValueError, match="deep_references"):
        EngineConfig.from_dict({"deep_references": -5})
    for key in ("pnp_pool_size", "pnp_pool_seeds"):
        with pytest.raises(ValueError, match=key):
            EngineConfig(**{key: 0})
    with pytest.raises(ValueError, match="pnp_spread_max"):
        EngineConfig(pnp_spread_max=-1)
    # the pool's radius, the deep places and the verdict's keypoint thresholds are constants
    for gone in ("pnp_pool_m", "deep_places", "sparse_min_inliers", "sparse_accept"):
        with pytest.raises(ValueError, match="unknown engine option"):
            EngineConfig(**{gone: 1})
