"""SIFT + PnP-RANSAC, keypoint lifting and SfM triangulation on a textured plane."""
from __future__ import annotations

import numpy as np
import pytest

import eval_plane as P
from cloudvision_vps.evaluation.baselines.features import extract_sift, match_mutual_ratio
from cloudvision_vps.evaluation.baselines.lifting import lift_keypoints
from cloudvision_vps.evaluation.baselines.retrieval import RetrievalOnly, make_retriever
from cloudvision_vps.evaluation.baselines.sfm import SfmConfig, select_pairs, triangulate_map
from cloudvision_vps.evaluation.baselines.sift_pnp import SiftPnP, SiftPnPConfig
from cloudvision_vps.geometry import Camera, Pose


@pytest.fixture(scope="module")
def plane_map():
    return P.make_map()


def test_sift_pnp_recovers_pose(plane_map):
    m, tex = plane_map
    query = P.render(tex, P.QUERY_POSE)
    row = SiftPnP.from_map(m, make_retriever("thumbnail"))
    assert all(len(e.xyz) > 50 for e in row.entries)
    # lifted keypoints lie on the plane
    assert np.abs(row.entries[0].xyz[:, 2] - P.DEPTH).max() < 0.01
    T, info = row.localize(query, P.CAMERA)
    assert T is not None, info
    dt, dr = T.distance(P.QUERY_POSE)
    assert dt < 0.01 and dr < 0.2
    assert info["num_inliers"] >= 50 and len(info["references"]) == 3


def test_sift_pnp_fails_cleanly_on_blank_query(plane_map):
    m, _ = plane_map
    row = SiftPnP.from_map(m, make_retriever("thumbnail"), SiftPnPConfig(top_k=1))
    T, info = row.localize(np.zeros((P.H, P.W, 3), np.uint8), P.CAMERA)
    assert T is None and "matches" in info["message"]


def test_retrieval_only_returns_a_database_pose(plane_map):
    m, tex = plane_map
    row = RetrievalOnly.from_map(m, make_retriever("thumbnail"))
    T, info = row.localize(P.render(tex, m.images[1].T_map_cam), P.CAMERA)
    assert info["references"] == [m.images[1].name] and np.allclose(T.t, m.images[1].T_map_cam.t)


def test_lifting_respects_occlusion():
    cam = Camera.pinhole(40, 30, 30.0, 30.0, 19.5, 14.5)
    T = Pose.identity()
    # a foreground point at 1 m and a background point at 3 m, both projecting near (20, 15)
    pts = np.array([[0.5 / 30, 0.5 / 30, 1.0], [3 * 1.0 / 30, 3 * 0.4 / 30, 3.0],
                    [3 * 10.5 / 30, 0.0, 3.0]])
    xyz, ok = lift_keypoints(np.array([[20.0, 15.0], [20.5, 15.0], [30.0, 14.5], [5.0, 5.0]]), pts, T, cam)
    assert ok.tolist() == [True, True, True, False]
    assert xyz[0, 2] == pytest.approx(1.0) and xyz[1, 2] == pytest.approx(1.0)  # not the 3 m point
    assert xyz[2, 2] == pytest.approx(3.0)
    # the 3D point is on the keypoint's ray
    assert np.allclose(xyz[1, :2] / xyz[1, 2], (np.array([20.5, 15.0]) - cam.c) / 30.0)


def test_matching_is_mutual():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 16)).astype(np.float32)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    perm = rng.permutation(50)
    b = a[perm] + 0.01 * rng.normal(size=(50, 16)).astype(np.float32)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    m = match_mutual_ratio(a, b)
    assert len(m) == 50 and np.all(perm[m[:, 1]] == m[:, 0])
    assert len(match_mutual_ratio(a[:1], b)) == 0


def test_sfm_triangulation_on_plane(plane_map):
    m, tex = plane_map
    sfm = triangulate_map(m)
    sfm.validate()
    assert sfm.num_points > 100 and sfm.metadata["source"] == "sfm-triangulation"
    err = np.abs(sfm.points[:, 2] - P.DEPTH)
    assert np.median(err) < 0.005 and np.percentile(err, 90) < 0.02
    # co-visibility: each point is observed by >= 2 images, and projects inside them
    counts = np.bincount(sfm.covis_indices, minlength=sfm.num_points)
    assert counts.min() >= 2
    for i, im in enumerate(sfm.images):
        _, vis = im.camera.project(im.T_map_cam.inverse().transform(sfm.points[sfm.covisible(i)]))
        assert vis.all()
    # and it is good enough for PnP
    T, _ = SiftPnP.from_map(sfm, make_retriever("thumbnail")).localize(P.render(tex, P.QUERY_POSE), P.CAMERA)
    assert T is not None and T.distance(P.QUERY_POSE)[0] < 0.01


def test_sfm_pair_selection():
    poses = [Pose(np.eye(3), [x, 0, 0]) for x in (0.0, 0.5, 1.0, 10.0)]
    assert select_pairs(poses, SfmConfig(neighbours=1)) == [(0, 1), (1, 2)]
    assert select_pairs(poses[:1], SfmConfig()) == []


def test_sift_on_blank_image_is_empty():
    f = extract_sift(np.zeros((40, 40, 3), np.uint8))
    assert len(f) == 0 and f.descriptors.shape == (0, 128)


def test_retriever_names(plane_map):
    m, tex = plane_map
    with pytest.raises(ValueError, match="valid: auto, engine, onnx, thumbnail"):
        make_retriever("bogus")
    for name in ("onnx", "engine"):
        try:
            r = make_retriever(name)
        except (LookupError, ImportError) as exc:  # checkout without the shipped models/engine
            pytest.skip(f"{name} retriever unavailable: {exc}")
        row = RetrievalOnly.from_map(m, r)
        _, info = row.localize(P.render(tex, m.images[2].T_map_cam), P.CAMERA)
        assert info["references"] == [m.images[2].name]
