"""``SparseInitializer.match_many`` (one matrix product for many references) gives the pairs
of the brute-force ``match`` (per reference), and ``QueryMatches`` exposes them in the order
they are asked for."""
import numpy as np
import pytest

from cloudvision_vps.server.engine.init import Keypoints3D, QueryMatches, SparseInitializer


def _sift_like(rng, n):
    """SIFT-like descriptors: integers in [0, 255] stored as float32, as OpenCV's; many
    duplicated values so that ties occur."""
    return np.round(rng.gamma(1.0, 20.0, (n, 128))).clip(0, 255).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_match_many_equals_match(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    init = SparseInitializer("sift", ratio=0.85)
    q = _sift_like(rng, 300)
    refs = [_sift_like(rng, n) for n in (0, 1, 2, 50, 400, 700)]
    refs.append(np.concatenate([q[:40] + 1, _sift_like(rng, 100)]))  # near copies: real matches
    refs.append(np.concatenate([q[:30], q[:30]]))                      # exact ties: no match
    monkeypatch.setattr("cloudvision_vps.server.engine.init.MATCH_COLUMNS", 500)  # several chunks
    got = init.match_many(q, refs)
    want = [init.match(q, r) for r in refs]
    assert len(got) == len(want)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    assert len(got[-2]) >= 30 and len(got[-1]) == 0


def test_match_many_falls_back_for_non_integer_descriptors():
    rng = np.random.default_rng(3)
    init = SparseInitializer("sift")
    q = rng.random((50, 128), dtype=np.float32)
    refs = [rng.random((60, 128), dtype=np.float32)]
    np.testing.assert_array_equal(init.match_many(q, refs)[0], init.match(q, refs[0]))


def _query_and_map(seed: int, images: int):
    """A query's keypoints (120, SIFT-like) and ``images`` database images sharing 20 of
    them each -> (initializer, query keypoints, database, QueryMatches with the keypoints set)."""
    rng = np.random.default_rng(seed)
    init = SparseInitializer("sift")
    kq = (rng.random((120, 2)) * 100, _sift_like(rng, 120))
    db = {i: Keypoints3D(rng.random((80, 3)).astype(np.float32),
                         np.concatenate([kq[1][i * 10:i * 10 + 20], _sift_like(rng, 60)]))
          for i in range(images)}
    qm = QueryMatches(init, np.zeros((4, 4, 3), np.uint8), db.__getitem__)
    qm._kq = kq
    return init, kq, db, qm


def test_query_matches_expected_batch_keeps_request_order():
    init, kq, db, qm = _query_and_map(4, 5)
    qm.expect([3, 1, 4])
    first = qm.matches(1)                    # matches 3, 1, 4 at once; exposes only 1
    assert list(qm._cache) == [1]
    qm.matches(0)                            # not expected: matched alone
    qm.matches(3)
    assert list(qm._cache) == [1, 0, 3]
    for i in (1, 0, 3):
        m = init.match(kq[1], db[i].descriptors)
        np.testing.assert_array_equal(qm.matches(i)[2], m[:, 0])
    np.testing.assert_array_equal(first[1], kq[0][init.match(kq[1], db[1].descriptors)[:, 0]])


def test_query_matches_pool_matched_in_one_go_same_pairs_and_order(monkeypatch):
    calls = []
    many = SparseInitializer.match_many
    monkeypatch.setattr(SparseInitializer, "match_many",
                        lambda self, q, refs: calls.append(len(refs)) or many(self, q, refs))
    init, kq, db, qm = _query_and_map(5, 6)
    qm.expect([0])
    qm.matches(5)                                   # asked before: stays where it is
    ids = [4, 2, 5, 3]
    todo = [i for i in ids if i not in qm._cache]
    monkeypatch.setattr(init, "pnp", lambda obj, img, camera: None)
    assert qm.pnp(ids, camera=None) is None
    assert calls[-1] == len(todo) == 3
    assert list(qm._cache) == [5, 4, 2, 3]
    for i in ids:
        np.testing.assert_array_equal(qm.matches(i)[2], init.match(kq[1], db[i].descriptors)[:, 0])
