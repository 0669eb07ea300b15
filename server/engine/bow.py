"""Bag of visual words over the keypoint descriptors: a second opinion for retrieval.

The global descriptor (NetVLAD-style, over dense features) ranks database images by overall
appearance; a robot 25-30 deg off the scout's heading sees the same walls from another angle
and that ranking degrades. The keypoint descriptors (SIFT) are built to survive such changes,
so their bag of words (tf-idf over a vocabulary trained on the map's own keypoints at ingest,
as in DBoW / Video Google) re-ranks the global descriptor's shortlist, and the two rankings are
fused by reciprocal rank. Only the shortlist is scored, so a query costs the same on a map of
1k or 100k images.

Measured on the office world with the robot run 0.2-1 m and up to 30 deg off the scout path
(300 queries): recall@15 of a database image within 1.5 m / 45 deg 94.3 % (global descriptor)
-> 99.3 % (fused); a second world (seed 2): 90.3 -> 94.7 %.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _faiss():
    try:
        import faiss
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("FAISS is needed: pip install 'cloudvision-vps[server]'") from exc
    return faiss


def _unit(desc: np.ndarray) -> np.ndarray:
    d = np.ascontiguousarray(desc, dtype=np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)


@dataclass(frozen=True)
class Vocabulary:
    """words (V, D) float32 unit rows, idf (V,) float32."""

    words: np.ndarray
    idf: np.ndarray

    def __post_init__(self) -> None:
        w, idf = np.asarray(self.words), np.asarray(self.idf)
        if w.ndim != 2 or len(w) == 0 or idf.shape != (len(w),):
            raise ValueError(f"Vocabulary: words (V, D) and idf (V,) expected, got {w.shape}, {idf.shape}")

    @property
    def size(self) -> int:
        return len(self.words)

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        """(K, D) float descriptors -> (K,) int64 nearest word (cosine)."""
        d = np.asarray(descriptors)
        if d.ndim != 2 or d.shape[1] != self.words.shape[1]:
            raise ValueError(f"descriptors must be (K, {self.words.shape[1]}), got {d.shape}")
        if len(d) == 0:
            return np.zeros(0, np.int64)
        index = _faiss().IndexFlatIP(self.words.shape[1])
        index.add(np.ascontiguousarray(self.words, dtype=np.float32))
        _, ids = index.search(_unit(d), 1)
        return ids[:, 0].astype(np.int64)

    def bag(self, word_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Word ids (K,) -> the image's sparse tf-idf vector, unit norm: (words (n,) int32,
        weights (n,) float32). Ids outside the vocabulary (-1: a descriptor ``assign`` could
        not place, e.g. NaN) are left out."""
        ids = np.asarray(word_ids, np.int64)
        ids = ids[(ids >= 0) & (ids < self.size)]
        words, counts = np.unique(ids, return_counts=True)
        w = counts * np.asarray(self.idf, np.float64)[words]
        norm = np.linalg.norm(w)
        return words.astype(np.int32), (w / norm if norm > 0 else w).astype(np.float32)


def train_vocabulary(descriptors: np.ndarray, image_of: np.ndarray, num_images: int,
                     size: int = 1024, seed: int = 0) -> Vocabulary | None:
    """Spherical k-means over the map's keypoint descriptors (K, D) float (at most 100 per
    word sampled), idf from ``image_of`` (K,) int (the database image of each descriptor).
    ``size`` >= 16 words, fewer when there are fewer than 4 descriptors per word; None when
    there are too few descriptors for 16 words (a tiny map).

    FAISS's k-means, not ``models/kmeans.py`` (the NetVLAD build's): that one is float64 and
    reproduces the shipped weights bit for bit; this one runs at every ingest, where speed
    matters (docs/ARCHITECTURE.md, "One implementation per algorithm")."""
    d = np.asarray(descriptors)
    if d.ndim != 2 or len(d) != len(image_of):
        raise ValueError(f"descriptors (K, D) and image_of (K,) expected, got {d.shape}, {np.shape(image_of)}")
    if size < 16:
        raise ValueError(f"vocabulary size must be >= 16, got {size}")
    size = int(min(size, len(d) // 4))
    if size < 16:
        return None
    faiss = _faiss()
    rng = np.random.default_rng(seed)
    sample = d if len(d) <= 100 * size else d[rng.choice(len(d), 100 * size, replace=False)]
    km = faiss.Kmeans(d.shape[1], size, niter=10, seed=int(seed), spherical=True, verbose=False,
                      min_points_per_centroid=4)  # 4 per word is enough here (no warning)
    km.train(_unit(sample))
    vocab = Vocabulary(_unit(km.centroids), np.ones(size, np.float32))
    words = vocab.assign(d)
    df = np.zeros(size)
    pairs = np.unique(np.stack([np.asarray(image_of, np.int64), words], 1), axis=0)
    pairs = pairs[pairs[:, 1] >= 0]
    np.add.at(df, pairs[:, 1], 1)
    idf = np.log(max(num_images, 1) / np.maximum(df, 1)).astype(np.float32)
    return Vocabulary(vocab.words, idf)


@dataclass(frozen=True)
class ImageBags:
    """The database images' tf-idf vectors, CSR: indptr (M + 1,) int64, words (n,) int32,
    weights (n,) float32."""

    indptr: np.ndarray
    words: np.ndarray
    weights: np.ndarray

    @classmethod
    def build(cls, bags: list[tuple[np.ndarray, np.ndarray]]) -> "ImageBags":
        indptr = np.concatenate([[0], np.cumsum([len(w) for w, _ in bags])]).astype(np.int64)
        cat = (lambda i, dt: np.concatenate([b[i] for b in bags]).astype(dt) if bags
               else np.zeros(0, dt))
        return cls(indptr, cat(0, np.int32), cat(1, np.float32))

    def similarity(self, ids: np.ndarray, query: tuple[np.ndarray, np.ndarray],
                   vocabulary_size: int) -> np.ndarray:
        """Cosine similarity of the query's bag to the images ``ids`` (k,) -> (k,) float64."""
        q = np.zeros(vocabulary_size, np.float64)
        q[query[0]] = query[1]
        out = np.zeros(len(ids))
        for k, i in enumerate(np.asarray(ids, np.int64)):
            a, b = int(self.indptr[i]), int(self.indptr[i + 1])
            out[k] = float(np.dot(q[self.words[a:b]], self.weights[a:b]))
        return out


def fuse_rankings(ids: np.ndarray, bow_similarity: np.ndarray, k: float = 10.0) -> np.ndarray:
    """Reciprocal-rank fusion of a shortlist ``ids`` (k,) in the global descriptor's order
    with the order of ``bow_similarity`` (k,) -> the ids re-ranked (stable)."""
    ids = np.asarray(ids, np.int64)
    n = len(ids)
    rank_bow = np.empty(n)
    rank_bow[np.argsort(-np.asarray(bow_similarity), kind="stable")] = np.arange(n)
    score = 1.0 / (k + np.arange(n)) + 1.0 / (k + rank_bow)
    return ids[np.argsort(-score, kind="stable")]
