"""Multi-view reference features (``extract.fuse_views``): which samples of a point are averaged."""
from __future__ import annotations

import numpy as np

from cloudvision_vps.server.engine import extract


def _unit(v):
    v = np.asarray(v, np.float32)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _case():
    """Point 0 at the origin seen by image 0 from 2 m, image 1 from 2 m along a ray 10 deg
    off, image 2 along a ray 40 deg off and image 3 from 4 m on image 0's ray; point 1 seen by
    image 0 only. Image i's samples: rows indptr[i]:indptr[i + 1]."""
    a10, a40 = np.radians(10.0), np.radians(40.0)
    centres = np.array([[0, 0, -2], [2 * np.sin(a10), 0, -2 * np.cos(a10)],
                        [2 * np.sin(a40), 0, -2 * np.cos(a40)], [0, 0, -4]], np.float64)
    points = np.array([[0, 0, 0], [1, 0, 0]], np.float32)
    point_ids = np.array([0, 1, 0, 0, 0], np.int32)
    indptr = np.array([0, 2, 3, 4, 5])
    f = _unit([[1, 0, 0], [0, 0, 1], [0, 1, 0], [0, 0.6, 0.8], [0.6, 0, 0.8]]).astype(np.float16)
    conf = np.array([[0.2], [0.9], [0.6], [1.0], [0.4]], np.float16)
    return point_ids, indptr, [f], conf, points, centres


def test_samples_along_similar_rays_are_averaged_others_kept():
    ids, indptr, feats, conf, points, centres = _case()
    (out,), c = extract.fuse_views(ids, indptr, feats, conf, points, centres, 20.0, 1.5)
    assert out.dtype == np.float16 and out.shape == feats[0].shape and c.dtype == np.float16
    both = _unit([1, 1, 0])  # images 0 and 1 (10 deg apart): the mean, unit length
    np.testing.assert_allclose(out[0], both, atol=1e-3)
    np.testing.assert_allclose(out[2], both, atol=1e-3)
    np.testing.assert_allclose(c[[0, 2], 0], [0.4, 0.4], atol=1e-3)
    np.testing.assert_allclose(out[3], feats[0][3], atol=1e-3)  # 40 deg off: its own
    np.testing.assert_allclose(out[4], feats[0][4], atol=1e-3)  # twice as far: its own
    np.testing.assert_allclose(out[1], feats[0][1], atol=1e-3)  # seen once: its own
    np.testing.assert_allclose(c[[1, 3, 4], 0], conf[[1, 3, 4], 0], atol=1e-3)


def test_wider_limits_take_every_view_and_chunks_change_nothing(monkeypatch):
    ids, indptr, feats, conf, points, centres = _case()
    (wide,), _ = extract.fuse_views(ids, indptr, feats, conf, points, centres, 90.0, 3.0)
    every = _unit(np.sum(feats[0][[0, 2, 3, 4]].astype(np.float32), axis=0))
    np.testing.assert_allclose(wide[[0, 2, 3, 4]], np.tile(every, (4, 1)), atol=1e-3)
    # many points, processed in small chunks of pairs: the same numbers
    rng = np.random.default_rng(0)
    n_img, n_pts = 8, 400
    centres = rng.normal(0, 0.3, (n_img, 3))
    points = rng.normal(0, 1, (n_pts, 3)) + [0, 0, 4]
    rows = [np.sort(rng.choice(n_pts, 150, replace=False)) for _ in range(n_img)]
    indptr = np.r_[0, np.cumsum([len(r) for r in rows])]
    ids = np.concatenate(rows)
    feats = [_unit(rng.normal(size=(len(ids), c))).astype(np.float16) for c in (4, 8)]
    conf = rng.uniform(0, 1, (len(ids), 2)).astype(np.float16)
    ref, ref_c = extract.fuse_views(ids, indptr, feats, conf, points, centres, 15.0, 1.2)
    monkeypatch.setattr(extract, "_FUSE_CHUNK", 7)  # of 1 << 21
    got, got_c = extract.fuse_views(ids, indptr, feats, conf, points, centres, 15.0, 1.2)
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(np.linalg.norm(a.astype(np.float32), axis=1), 1.0, atol=2e-3)
    np.testing.assert_array_equal(ref_c, got_c)
    assert not np.array_equal(ref[0], feats[0])  # some points were fused


def test_no_samples():
    out, c = extract.fuse_views(np.zeros(0, np.int32), np.array([0, 0]), [np.zeros((0, 3), np.float16)],
                                np.zeros((0, 1), np.float16), np.zeros((0, 3)), np.zeros((1, 3)), 20.0, 1.5)
    assert out[0].shape == (0, 3) and c.shape == (0, 1)
