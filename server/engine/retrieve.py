"""Image retrieval: FAISS over L2-normalised global descriptors, or references near a prior.

Inner product on unit vectors is cosine similarity: ``IndexFlatIP`` is exact and the default;
``ivfpq`` (IVF + product quantisation, inner-product metric) is for maps with many thousands
of images. With a prior pose, retrieval is skipped: the references are the database images
whose camera centres are near the prior and whose viewing directions agree with it.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Pose

log = logging.getLogger(__name__)


def _faiss():
    try:
        import faiss
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("faiss is needed: pip install 'cloudvision-vps[server]'") from exc
    return faiss


def check_descriptors(desc: np.ndarray, name: str = "descriptors") -> np.ndarray:
    """(M, D) float32, rows L2-normalised here (zero rows stay zero)."""
    d = np.asarray(desc, dtype=np.float32)
    if d.ndim != 2 or d.shape[1] == 0 or not np.all(np.isfinite(d)):
        raise ValueError(f"{name} must be a finite (M, D) array, got shape {d.shape}")
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return np.ascontiguousarray(d / np.where(n > 0, n, 1.0))


def build_index(descriptors: np.ndarray, index_type: str = "flat", nlist: int = 64, pq_m: int = 16):
    """A FAISS inner-product index over ``descriptors`` (M, D) float32.

    ``ivfpq`` needs enough vectors to train (about 39 per cell); with fewer, or when ``pq_m``
    does not divide D, it falls back to the exact flat index (logged)."""
    faiss = _faiss()
    d = check_descriptors(descriptors)
    m, dim = d.shape
    if index_type == "ivfpq":
        nlist = min(nlist, m // 39)
        if nlist >= 1 and dim % pq_m == 0 and m >= 256:
            quant = faiss.IndexFlatIP(dim)
            index = faiss.IndexIVFPQ(quant, dim, nlist, pq_m, 8, faiss.METRIC_INNER_PRODUCT)
            index.train(d)
            index.add(d)
            index.nprobe = min(nlist, 8)
            return index
        log.warning("ivfpq index needs more images (have %d, D=%d, pq_m=%d): using flat", m, dim, pq_m)
    elif index_type != "flat":
        raise ValueError(f"unknown index_type {index_type!r}; valid: ['flat', 'ivfpq']")
    index = faiss.IndexFlatIP(dim)
    index.add(d)
    return index


def write_index(index, path) -> None:
    _faiss().write_index(index, str(path))


def read_index(path):
    return _faiss().read_index(str(path))


def search(index, descriptor: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Top-``k`` database images for one query descriptor (D,) -> ids (k',) int64 and
    similarities (k',) float32, best first (k' <= k; missing results dropped)."""
    q = check_descriptors(np.asarray(descriptor).reshape(1, -1), "query descriptor")
    if q.shape[1] != index.d:
        raise ValueError(f"query descriptor has D={q.shape[1]}, the index D={index.d}")
    sims, ids = index.search(q, int(min(k, index.ntotal)))
    keep = ids[0] >= 0
    return ids[0][keep].astype(np.int64), sims[0][keep]


@dataclass(frozen=True)
class CameraCentres:
    """Database camera centres (M, 3) float64 and optical axes (M, 3) float64 (the z axis of
    each ``T_map_cam``), computed once per map: pose-based reference search is then one
    vectorised pass, independent of Python-level work per database image."""

    centres: np.ndarray
    axes: np.ndarray

    @classmethod
    def from_poses(cls, T_map_cam: Sequence[Pose]) -> "CameraCentres":
        if not len(T_map_cam):
            return cls(np.zeros((0, 3)), np.zeros((0, 3)))
        return cls(np.stack([T.t for T in T_map_cam]), np.stack([T.R[:, 2] for T in T_map_cam]))

    def __len__(self) -> int:
        return len(self.centres)


def as_camera_centres(db: "CameraCentres | Sequence[Pose]") -> CameraCentres:
    return db if isinstance(db, CameraCentres) else CameraCentres.from_poses(db)


def references_near_prior(
    db: "CameraCentres | Sequence[Pose]", prior: Pose, k: int, max_distance_m: float,
    max_angle_deg: float,
) -> np.ndarray:
    """Database images near a prior ``T_map_cam``: camera centre within ``max_distance_m``
    and optical axis within ``max_angle_deg``, ranked by distance + 2 cm per degree of
    viewing angle -> ids (k',) int64 (may be empty). ``db``: the map's ``CameraCentres``
    (``PreparedMap.camera_centres``) or its ``T_map_cam`` list."""
    return references_near(db, prior.t, prior.R[:, 2], k, max_distance_m, max_angle_deg)


def references_near(
    db: "CameraCentres | Sequence[Pose]", centre: np.ndarray, axis: np.ndarray, k: int,
    max_distance_m: float, max_angle_deg: float,
) -> np.ndarray:
    """``references_near_prior`` for a camera centre (3,) and optical axis (3,)."""
    db = as_camera_centres(db)
    if not len(db):
        return np.zeros(0, dtype=np.int64)
    dist = np.linalg.norm(db.centres - centre, axis=1)
    ang = np.degrees(np.arccos(np.clip(db.axes @ axis, -1.0, 1.0)))
    ok = (dist <= max_distance_m) & (ang <= max_angle_deg)
    score = dist + 0.02 * ang
    ids = np.flatnonzero(ok)
    return ids[np.argsort(score[ids], kind="stable")][:k].astype(np.int64)
