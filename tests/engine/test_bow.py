"""Keypoint bag of words: vocabulary training and idf, tf-idf bags, shortlist similarity,
reciprocal-rank fusion, and the bag of words in a PreparedMap (ingest, save/load, checks)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera
from cloudvision_vps.server.engine import PreparedMap
from cloudvision_vps.server.engine.bow import ImageBags, Vocabulary, fuse_rankings, train_vocabulary
from cloudvision_vps.server.engine.ingest import prepare_map
from cloudvision_vps.server.engine.init import SparseInitializer
from cloudvision_vps.server.engine.networks import DenseFeatures

from synthetic import RoomScene, make_map, orbit_poses, simple_features

CAM = Camera.pinhole(240, 180, 180.0, 180.0, 119.5, 89.5)
BOW_FILES = ("bow_words", "bow_idf", "bow_indptr", "bow_ids", "bow_weights")


def _unit_rows(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def _clustered(n_centres=40, n_images=20, per_centre=6, noise=0.03, seed=0):
    """Descriptors (K, 128) float32 around ``n_centres`` random unit centres: each image has
    ``per_centre`` samples of each of its own random half of the centres, and two of centre 0
    (in every image). -> descriptors, centre of each (K,), image of each (K,)."""
    rng = np.random.default_rng(seed)
    centres = _unit_rows(rng.normal(size=(n_centres, 128)))
    desc, centre_of, image_of = [], [], []
    for i in range(n_images):
        subset = rng.choice(np.arange(1, n_centres), n_centres // 2 - 1, replace=False)
        c = np.concatenate([[0, 0], np.repeat(subset, per_centre)])
        desc.append(centres[c] + rng.normal(scale=noise, size=(len(c), 128)))
        centre_of.append(c)
        image_of.append(np.full(len(c), i))
    return (np.concatenate(desc).astype(np.float32), np.concatenate(centre_of),
            np.concatenate(image_of))


# ---------------------------------------------------------------------- vocabulary
def test_vocabulary_words_follow_the_clusters():
    desc, centre_of, image_of = _clustered()
    voc = train_vocabulary(desc, image_of, 20, size=40, seed=0)
    assert voc.size == 40 and voc.words.shape == (40, 128) and voc.words.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(voc.words, axis=1), 1.0, atol=1e-5)
    words = voc.assign(desc)
    assert words.shape == (len(desc),) and words.dtype == np.int64
    assert words.min() >= 0 and words.max() < 40
    # k-means from a random start splits a few clusters and merges a few others, but a
    # centre's samples mostly share its word and most centres keep a word of their own
    dominant = np.array([np.bincount(words[centre_of == c]).argmax() for c in range(40)])
    assert np.mean(words == dominant[centre_of]) > 0.9
    assert len(set(dominant)) >= 28
    # a fresh noisy sample of a training descriptor lands on its word
    rng = np.random.default_rng(5)
    again = desc[:300] + rng.normal(scale=0.01, size=(300, 128)).astype(np.float32)
    assert np.mean(voc.assign(again) == words[:300]) > 0.95


def test_a_larger_vocabulary_splits_clusters_but_never_mixes_them():
    desc, centre_of, image_of = _clustered(seed=1)
    voc = train_vocabulary(desc, image_of, 20, size=80, seed=1)
    words = voc.assign(desc)
    mixed = [w for w in np.unique(words) if len(np.unique(centre_of[words == w])) > 1]
    assert len(mixed) <= 2


def test_idf_is_log_of_images_over_document_frequency():
    desc, _, image_of = _clustered(seed=1)
    voc = train_vocabulary(desc, image_of, 20, size=40, seed=3)
    words = voc.assign(desc)
    df = np.array([len(np.unique(image_of[words == w])) for w in range(voc.size)])
    seen = df > 0
    assert voc.idf.dtype == np.float32 and np.sum(seen) > 30
    np.testing.assert_allclose(voc.idf[seen], np.log(20 / df[seen]), rtol=1e-5, atol=1e-6)
    assert np.all(np.isfinite(voc.idf)) and np.all(voc.idf >= 0)
    assert len(np.unique(df[seen])) > 3  # the check above saw several document frequencies


def test_words_in_every_image_carry_no_weight():
    desc, _, _ = _clustered(n_images=1, per_centre=4, seed=2)  # one image's descriptors ...
    rng = np.random.default_rng(0)
    copies = [desc + rng.normal(scale=1e-3, size=desc.shape).astype(np.float32) for _ in range(8)]
    image_of = np.repeat(np.arange(8), len(desc))              # ... seen by all 8 images
    voc = train_vocabulary(np.concatenate(copies), image_of, 8, size=16, seed=0)
    used = np.unique(voc.assign(desc))
    assert len(used) > 8
    np.testing.assert_allclose(voc.idf[used], 0.0, atol=1e-6)


def test_vocabulary_size_is_capped_by_the_descriptors():
    desc, _, image_of = _clustered(n_images=5, per_centre=2, seed=2)  # K = 200
    assert train_vocabulary(desc, image_of, 5, size=1024).size == 50
    assert train_vocabulary(desc[:64], image_of[:64], 5, size=1024).size == 16
    assert train_vocabulary(desc[:63], image_of[:63], 5, size=1024) is None
    assert train_vocabulary(desc[:0], image_of[:0], 5) is None


def test_vocabulary_input_errors():
    desc, _, image_of = _clustered(n_images=5, seed=2)
    with pytest.raises(ValueError, match="image_of"):
        train_vocabulary(desc, image_of[:-1], 5)
    with pytest.raises(ValueError, match="image_of"):
        train_vocabulary(desc.ravel(), image_of, 5)
    voc = train_vocabulary(desc, image_of, 5, size=16)
    with pytest.raises(ValueError, match="descriptors must be"):
        voc.assign(desc[:, :64])
    assert voc.assign(desc[:0]).shape == (0,)
    with pytest.raises(ValueError, match="idf"):
        Vocabulary(voc.words, voc.idf[:-1])
    with pytest.raises(ValueError, match="Vocabulary"):
        Vocabulary(np.zeros((0, 128), np.float32), np.zeros(0, np.float32))


# ---------------------------------------------------------------------- bags
def _vocabulary(v=12, d=8, seed=0) -> Vocabulary:
    rng = np.random.default_rng(seed)
    return Vocabulary(_unit_rows(rng.normal(size=(v, d))), rng.uniform(0.1, 3.0, v).astype(np.float32))


def test_bag_is_unit_tf_idf():
    voc = _vocabulary()
    words, weights = voc.bag(np.array([5, 3, 5, 1, 5, 3]))
    assert words.dtype == np.int32 and weights.dtype == np.float32
    np.testing.assert_array_equal(words, [1, 3, 5])
    raw = np.array([1, 2, 3]) * voc.idf[[1, 3, 5]]
    np.testing.assert_allclose(weights, raw / np.linalg.norm(raw), rtol=1e-6)
    assert np.linalg.norm(weights) == pytest.approx(1.0, abs=1e-6)


def test_bag_of_nothing_and_of_uninformative_words():
    voc = _vocabulary()
    words, weights = voc.bag(np.zeros(0, np.int64))
    assert words.shape == weights.shape == (0,)
    assert words.dtype == np.int32 and weights.dtype == np.float32
    idf = voc.idf.copy()
    idf[[2, 4]] = 0.0
    words, weights = Vocabulary(voc.words, idf).bag(np.array([2, 4, 4]))
    np.testing.assert_array_equal(words, [2, 4])
    np.testing.assert_array_equal(weights, [0.0, 0.0])  # zero, not NaN


def _random_bags(voc: Vocabulary, m: int, rng) -> list:
    return [voc.bag(rng.integers(0, voc.size, rng.integers(0, 15))) for _ in range(m)]


def test_similarity_matches_a_dense_reference():
    rng = np.random.default_rng(4)
    voc = _vocabulary(v=30)
    bags = _random_bags(voc, 25, rng)
    ib = ImageBags.build(bags)
    assert ib.indptr.dtype == np.int64 and len(ib.indptr) == 26
    assert ib.words.dtype == np.int32 and ib.weights.dtype == np.float32
    dense = np.zeros((25, 30))
    for i, (w, x) in enumerate(bags):
        dense[i, w] = x
    ids = rng.permutation(25)[:12]
    for _ in range(5):
        query = voc.bag(rng.integers(0, 30, 20))
        q = np.zeros(30)
        q[query[0]] = query[1]
        sim = ib.similarity(ids, query, voc.size)
        assert sim.shape == (12,)
        np.testing.assert_allclose(sim, dense[ids] @ q, atol=1e-6)


def test_similarity_is_one_with_itself_and_zero_without_shared_words():
    rng = np.random.default_rng(6)
    voc = _vocabulary(v=20)
    bags = [voc.bag(rng.integers(0, 10, 12)) for _ in range(4)]   # words 0-9
    bags += [voc.bag(rng.integers(10, 20, 12)) for _ in range(3)]  # words 10-19
    bags.append(voc.bag(np.zeros(0, np.int64)))                     # no keypoints
    ib = ImageBags.build(bags)
    for i in range(7):
        assert ib.similarity([i], bags[i], voc.size)[0] == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_array_equal(ib.similarity([4, 5, 6, 7], bags[0], voc.size), 0.0)
    np.testing.assert_array_equal(ib.similarity([0, 1, 2, 3, 7], bags[5], voc.size), 0.0)
    assert ib.similarity(np.zeros(0, np.int64), bags[0], voc.size).shape == (0,)
    empty = ImageBags.build([])
    np.testing.assert_array_equal(empty.indptr, [0])
    assert empty.words.shape == empty.weights.shape == (0,)


# ---------------------------------------------------------------------- fusion
def test_fusion_keeps_agreeing_orders():
    ids = np.array([42, 7, 19, 3, 88])
    np.testing.assert_array_equal(fuse_rankings(ids, np.array([0.9, 0.8, 0.5, 0.4, 0.1])), ids)
    np.testing.assert_array_equal(fuse_rankings(ids, np.zeros(5)), ids)  # ties: global order
    assert len(fuse_rankings(ids[:0], np.zeros(0))) == 0


def test_fusion_lifts_the_bag_of_words_favourite():
    ids = np.arange(100, 110)
    sim = np.linspace(0.9, 0.1, 10)
    sim[-1] = 1.0  # last by the global descriptor, first by the bag of words
    out = fuse_rankings(ids, sim, k=10)
    # reciprocal rank, k = 10: 1/19 + 1/10 beats 1/13 + 1/14 (global 3rd, words 4th),
    # not 1/12 + 1/13 (global 2nd, words 3rd)
    assert list(out).index(109) == 3
    np.testing.assert_array_equal(out[:3], [100, 101, 102])
    np.testing.assert_array_equal(out[4:], [103, 104, 105, 106, 107, 108])


def test_fusion_is_a_stable_permutation():
    rng = np.random.default_rng(8)
    for _ in range(20):
        ids = rng.choice(1000, 15, replace=False)
        sim = rng.random(15)
        out = fuse_rankings(ids, sim)
        assert out.dtype == np.int64
        np.testing.assert_array_equal(np.sort(out), np.sort(ids))
    # a swap of two neighbours gives equal fused scores: the global order wins the tie
    np.testing.assert_array_equal(fuse_rankings(np.array([5, 9]), np.array([0.1, 0.7])), [5, 9])


# ---------------------------------------------------------------------- prepared map
class _Dense:
    """Hand-made dense features (``simple_features``) with the DenseFeatureNet interface."""

    strides = (1, 2, 4)

    def __call__(self, image, camera):
        feats, confs = simple_features(image, self.strides)
        cams = [camera.scaled(f.shape[2] / camera.width, f.shape[1] / camera.height) for f in feats]
        return DenseFeatures(feats, confs, cams, self.strides)


def _colour_layout(image):
    """A crude global descriptor: the 8x6 thumbnail, mean removed."""
    import cv2

    x = cv2.resize(image, (8, 6), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    return x - x.mean()


@pytest.fixture(scope="module")
def room_map():
    return make_map(RoomScene(2), CAM, orbit_poses(6), spacing=0.08)


@pytest.fixture(scope="module")
def prepared(room_map):
    return prepare_map(room_map, _Dense(), _colour_layout, SparseInitializer("sift", 300),
                       max_points_per_image=200, bow_size=64)


def test_ingest_builds_the_bags_of_the_sift_keypoints(prepared):
    pm = prepared
    voc, bags = pm.vocabulary, pm.bags
    assert voc is not None and voc.size == min(64, int(pm.kp_indptr[-1]) // 4)
    assert len(bags.indptr) == pm.num_images + 1
    for i in range(pm.num_images):
        w, x = voc.bag(voc.assign(pm.keypoints(i).descriptors))
        a, b = int(bags.indptr[i]), int(bags.indptr[i + 1])
        np.testing.assert_array_equal(bags.words[a:b], w)
        np.testing.assert_allclose(bags.weights[a:b], x, atol=1e-6)
        assert bags.similarity([i], (w, x), voc.size)[0] == pytest.approx(1.0, abs=1e-5)


def test_ingest_without_a_bag_of_words(room_map):
    args = (room_map, _Dense(), _colour_layout)
    for kp, size in ((SparseInitializer("sift", 300), 0), (SparseInitializer("orb", 300), 64)):
        pm = prepare_map(*args, kp, max_points_per_image=50, bow_size=size)
        assert pm.vocabulary is None and pm.bags is None


def test_bag_of_words_survives_save_and_load(prepared, tmp_path):
    pm = prepared
    pm.save(tmp_path / "prep")
    for mmap in (True, False):
        pm2 = PreparedMap.load(tmp_path / "prep", mmap=mmap)
        np.testing.assert_array_equal(pm2.vocabulary.words, pm.vocabulary.words)
        np.testing.assert_array_equal(pm2.vocabulary.idf, pm.vocabulary.idf)
        for key in ("indptr", "words", "weights"):
            np.testing.assert_array_equal(getattr(pm2.bags, key), getattr(pm.bags, key))
        assert pm2.vocabulary.words.dtype == np.float32 and pm2.bags.words.dtype == np.int32


def test_maps_prepared_before_the_bag_of_words_still_load(prepared, tmp_path):
    folder = prepared.save(tmp_path / "prep")
    for name in BOW_FILES:
        (folder / f"{name}.npy").unlink()
    pm = PreparedMap.load(folder)
    assert pm.vocabulary is None and pm.bags is None
    assert pm.names == prepared.names
    pm.save(tmp_path / "again")  # and saves without them
    assert not any((tmp_path / "again" / f"{n}.npy").exists() for n in BOW_FILES)


def test_check_names_inconsistent_bags(prepared):
    pm, b = prepared, prepared.bags
    bad_id = b.words.copy()
    bad_id[0] = prepared.vocabulary.size
    negative = b.words.copy()
    negative[-1] = -1
    cases = [
        (ImageBags(b.indptr, bad_id, b.weights), "outside the vocabulary"),
        (ImageBags(b.indptr, negative, b.weights), "outside the vocabulary"),
        (ImageBags(b.indptr[:-1], b.words, b.weights), "indptr"),
        (ImageBags(b.indptr, b.words, b.weights[:-1]), "indptr"),
    ]
    for bags, message in cases:
        with pytest.raises(ValueError, match=message):
            dataclasses.replace(pm, bags=bags).check()
    with pytest.raises(ValueError, match="vocabulary and bags"):
        dataclasses.replace(pm, bags=None).check()
    with pytest.raises(ValueError, match="vocabulary and bags"):
        dataclasses.replace(pm, vocabulary=None).check()
    pm.check()  # the original is untouched


def test_load_rejects_broken_bag_files(prepared, tmp_path):
    folder = prepared.save(tmp_path / "prep")
    ids = np.load(folder / "bow_ids.npy")
    ids[0] = prepared.vocabulary.size + 3
    np.save(folder / "bow_ids.npy", ids)
    with pytest.raises(ValueError, match="outside the vocabulary"):
        PreparedMap.load(folder)
    folder = prepared.save(tmp_path / "prep", overwrite=True)
    np.save(folder / "bow_idf.npy", np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="bag of words"):
        PreparedMap.load(folder)
    folder = prepared.save(tmp_path / "prep", overwrite=True)
    (folder / "bow_indptr.npy").unlink()
    with pytest.raises(ValueError, match="bow_indptr"):
        PreparedMap.load(folder)
