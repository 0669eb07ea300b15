"""Map ingest: from a MapData to a PreparedMap (global descriptors, FAISS index, cached
reference features at co-visible points, lifted keypoints)."""
from __future__ import annotations

import logging
import time
from typing import Callable

import numpy as np

from cloudvision_vps.geometry import Camera

from . import extract, retrieve
from .init import SparseInitializer
from .networks import DenseFeatureNet, GlobalDescriptorNet
from .prepared import PreparedMap

log = logging.getLogger(__name__)

# The map side (constants: no user would choose them; recorded in the prepared map's info)
MAX_POINTS_PER_IMAGE = 3000  # cached reference points per database image
IVF_NLIST = 64               # IVF cells of an "ivfpq" index
PQ_M = 16                    # its PQ sub-quantisers
SEED = 0                     # the sampling of the cached points
#: multi-view reference features (``extract.fuse_views``): a point's samples in the images
#: that see it along rays within this angle and at distances within this ratio are averaged
#: (tum-fr1-rpy: median 1.94 -> 1.52 cm, 1.336 -> 1.225 deg; all the views: office off the
#: scout path loses 2 queries, 20 deg keeps them; server/engine/README.md)
FUSE_RAY_DEG = 20.0
FUSE_SCALE = 1.5
#: what ``Localizer.ingest_info`` records of them (``prepared.MAP_ONLY``)
RECORDED = {"max_points_per_image": MAX_POINTS_PER_IMAGE, "ivf_nlist": IVF_NLIST, "pq_m": PQ_M,
            "seed": SEED, "fuse_ray_deg": FUSE_RAY_DEG, "fuse_scale": FUSE_SCALE}


def decode_image(data: bytes, camera: Camera, name: str) -> np.ndarray:
    """Encoded PNG/JPEG bytes -> (H, W, 3) uint8 RGB, checked against the camera size."""
    from cloudvision_vps.geometry.imagefile import decode_image as decode

    if not data:
        raise ValueError(f"image {name!r}: no image data (read the map with load_images=True)")
    return decode(data, f"image {name!r}", size=camera.size)


def _check_map(map_data) -> None:
    for key in ("points", "images", "covis_indptr", "covis_indices"):
        if not hasattr(map_data, key):
            raise ValueError(f"map data has no {key!r}")
    pts = np.asarray(map_data.points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"map points must be (N, 3), got {pts.shape}")
    if len(map_data.covis_indptr) != len(map_data.images) + 1:
        raise ValueError("covis_indptr must have one entry more than there are images")
    if not map_data.images:
        raise ValueError("map has no database images")


def pose_noise(metadata: dict | None) -> list | None:
    """The map's pose noise (``metadata["pose_consistency"]["covariance"]``, written by ``map
    build``: mapstore/build/consistency.py), a (6, 6) second moment over (camera centre m,
    rotation rad, map axes) as a list, or None when the map has none. A malformed one is a
    ValueError naming it (a map file is user input)."""
    pc = (metadata or {}).get("pose_consistency") if isinstance(metadata, dict) else None
    if pc is None:
        return None
    try:
        C = np.asarray(pc["covariance"], np.float64)
        ok = C.shape == (6, 6) and np.all(np.isfinite(C)) and np.allclose(C, C.T, atol=1e-12)
        ok = ok and float(np.linalg.eigvalsh(C).min()) >= -1e-12 and float(np.abs(C).max()) < 1e2
    except (KeyError, TypeError, ValueError, np.linalg.LinAlgError):
        ok = False
    if not ok:
        raise ValueError("map metadata pose_consistency.covariance must be a finite, symmetric, "
                         "positive semi-definite 6x6 matrix (m^2, rad^2)")
    return C.tolist()


def prepare_map(map_data, dense: DenseFeatureNet, global_net: GlobalDescriptorNet,
                keypoints: SparseInitializer, index_type: str = "flat", ivf_nlist: int = IVF_NLIST,
                pq_m: int = PQ_M, max_points_per_image: int = MAX_POINTS_PER_IMAGE, seed: int = SEED,
                progress: Callable[[int, int], None] | None = None, info: dict | None = None) -> PreparedMap:
    _check_map(map_data)
    noise = pose_noise(getattr(map_data, "metadata", None))  # checked before the long part
    points = np.ascontiguousarray(map_data.points, dtype=np.float32)
    indptr = np.asarray(map_data.covis_indptr, dtype=np.int64)
    indices = np.asarray(map_data.covis_indices)
    rng = np.random.default_rng(seed)
    n = len(map_data.images)
    descs, samples, kps = [], [], []
    for i, im in enumerate(map_data.images):
        image = decode_image(im.data, im.camera, im.name)
        covis = indices[indptr[i]:indptr[i + 1]]
        descs.append(global_net(image))
        feats = dense(image, im.camera)
        samples.append(extract.reference_samples(feats, im.camera, im.T_map_cam, points, covis,
                                                 max_points_per_image, rng))
        kps.append(keypoints.prepare(image, im.camera, im.T_map_cam, points[covis]))
        if progress is not None:
            progress(i + 1, n)
    descriptors = retrieve.check_descriptors(np.stack(descs))
    n_levels = len(dense.strides)
    ref_indptr = np.concatenate([[0], np.cumsum([len(s.point_ids) for s in samples])])
    kp_indptr = np.concatenate([[0], np.cumsum([len(k.xyz) for k in kps])])
    ref_point_ids = np.concatenate([s.point_ids for s in samples]).astype(np.int32)
    t0 = time.perf_counter()
    ref_features, ref_conf = extract.fuse_views(
        ref_point_ids, ref_indptr, [np.concatenate([s.features[lvl] for s in samples])
                                    for lvl in range(n_levels)],
        np.concatenate([s.confidence for s in samples]), points,
        np.array([im.T_map_cam.t for im in map_data.images]), FUSE_RAY_DEG, FUSE_SCALE)
    log.info("prepared %d images: %d cached point samples (multi-view features: %.1f s), "
             "%d keypoints", n, ref_indptr[-1], time.perf_counter() - t0, kp_indptr[-1])
    pm = PreparedMap(
        names=[im.name for im in map_data.images],
        cameras=[im.camera for im in map_data.images],
        T_map_cam=[im.T_map_cam for im in map_data.images],
        points=points,
        descriptors=descriptors,
        index=retrieve.build_index(descriptors, index_type, ivf_nlist, pq_m),
        strides=tuple(dense.strides),
        ref_indptr=ref_indptr.astype(np.int64),
        ref_point_ids=ref_point_ids,
        ref_features=ref_features,
        ref_conf=ref_conf,
        kp_indptr=kp_indptr.astype(np.int64),
        kp_xyz=np.concatenate([k.xyz for k in kps]),
        kp_desc=np.concatenate([k.descriptors for k in kps]),
        info=dict(info or {}) | {"pose_noise": noise},
    )
    pm.check()
    return pm
