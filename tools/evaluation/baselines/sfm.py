"""The SfM map of the *dense alignment on an SfM map* row: points triangulated from the
database images with their known poses, by COLMAP's point triangulator (``pycolmap``), as
hloc's ``triangulation.py`` does it.

Recipe (one ``main``-like function, ``triangulate_map``):
1. a COLMAP reconstruction with the database images, their cameras and their known poses
   (no points), and a COLMAP database with the same cameras, rigs, frames and images;
2. RootSIFT keypoints on every database image (``features.extract_sift``, hloc's SIFT recipe),
   written to the database (COLMAP pixels: +0.5);
3. pairs: each image with its ``neighbours`` nearest database images (camera centres closer
   than ``max_pair_distance_m``, optical axes within ``max_pair_angle_deg``; hloc's
   ``pairs_from_poses``);
4. mutual-NN + ratio matches per pair, verified against the known poses (hloc's
   ``geometric_verification``: Sampson distance to the pair's epipolar geometry below
   ``epipolar_px``) and written as the pair's two-view geometry;
5. ``pycolmap.triangulate_points``: COLMAP's triangulation with known poses: multi-view
   tracks built, continued, merged and completed over all verified matches, points filtered
   by triangulation angle (``min_angle_deg``) and reprojection error (``max_reproj_px``), and
   refined by bundle adjustment with the poses and the cameras held fixed.

The result is a ``MapData`` with the same database images (names, cameras, poses, image files)
as the input map, the triangulated points, their colours and the co-visibility CSR (each
point's track).
"""
from __future__ import annotations

import logging
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, skew

from .base import decode_image
from .features import extract_sift, match_mutual_ratio, undistort_pixels

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SfmConfig:
    max_keypoints: int = 4096
    ratio: float = 0.8
    neighbours: int = 5  # pairs per image
    max_pair_distance_m: float = 3.0
    max_pair_angle_deg: float = 60.0
    epipolar_px: float = 2.0  # Sampson distance to the known poses' epipolar geometry
    min_angle_deg: float = 1.5  # COLMAP's default triangulation angle
    max_reproj_px: float = 4.0  # COLMAP's default filter / merge / complete error
    min_track: int = 2  # observations a point needs (COLMAP drops shorter tracks itself)


def select_pairs(poses: Sequence[Pose], cfg: SfmConfig) -> list[tuple[int, int]]:
    """(i, j) with i < j: each image with its nearest co-oriented neighbours."""
    if len(poses) < 2:
        return []
    C = np.stack([T.t for T in poses])
    Z = np.stack([T.R[:, 2] for T in poses])
    dist = np.linalg.norm(C[:, None] - C[None], axis=2)
    ang = np.degrees(np.arccos(np.clip(Z @ Z.T, -1.0, 1.0)))
    ok = (dist <= cfg.max_pair_distance_m) & (ang <= cfg.max_pair_angle_deg)
    np.fill_diagonal(ok, False)
    pairs = set()
    for i in range(len(poses)):
        cand = np.flatnonzero(ok[i])
        for j in cand[np.argsort(dist[i, cand])][: cfg.neighbours]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def _sampson(uv_a: np.ndarray, uv_b: np.ndarray, F: np.ndarray) -> np.ndarray:
    xa = np.hstack([uv_a, np.ones((len(uv_a), 1))])
    xb = np.hstack([uv_b, np.ones((len(uv_b), 1))])
    Fxa, Ftxb = xa @ F.T, xb @ F
    num = np.sum(xb * Fxa, axis=1) ** 2
    den = Fxa[:, 0] ** 2 + Fxa[:, 1] ** 2 + Ftxb[:, 0] ** 2 + Ftxb[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-12))


def _fundamental(T_map_a: Pose, K_a: np.ndarray, T_map_b: Pose, K_b: np.ndarray) -> np.ndarray:
    T_b_a = T_map_b.inverse() @ T_map_a  # camera a -> camera b
    E = skew(T_b_a.t) @ T_b_a.R
    return np.linalg.inv(K_b).T @ E @ np.linalg.inv(K_a)


def _colmap_camera(pycolmap, camera: Camera, camera_id: int):
    """Our camera (COLMAP model and parameter order, pixel centres at integers) -> COLMAP's
    (pixel centres at +0.5: the principal point moves by half a pixel)."""
    params = np.asarray(camera.params, dtype=np.float64).copy()
    n_focal = 1 if camera.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") else 2
    params[n_focal:n_focal + 2] += 0.5
    return pycolmap.Camera(model=camera.model, width=camera.width, height=camera.height,
                           params=params, camera_id=camera_id)


def _known_pose_model(pycolmap, cams: Sequence[Camera], poses: Sequence[Pose], names: Sequence[str]):
    """A reconstruction with the images, cameras and known poses, and no points (ids 1..M)."""
    rec = pycolmap.Reconstruction()
    for i, (cam, T_map_cam, name) in enumerate(zip(cams, poses, names), start=1):
        rec.add_camera_with_trivial_rig(_colmap_camera(pycolmap, cam, i))
        T_cam_map = T_map_cam.inverse()
        cam_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(T_cam_map.R), T_cam_map.t)
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=i, image_id=i),
                                         cam_from_world)
    return rec


def _database(pycolmap, path: Path, rec):
    """A COLMAP database with the reconstruction's cameras, rigs, frames and images."""
    db = pycolmap.Database.open(str(path))
    for cam in rec.cameras.values():
        db.write_camera(cam, use_camera_id=True)
    for rig in rec.rigs.values():
        db.write_rig(rig, use_rig_id=True)
    for frame in rec.frames.values():
        db.write_frame(frame, use_frame_id=True)
    for image in rec.images.values():
        db.write_image(image, use_image_id=True)
    return db


def triangulate_map(map_data, config: SfmConfig = SfmConfig(),
                    images_rgb: Sequence[np.ndarray] | None = None):
    """Build the SfM ``MapData`` from ``map_data``'s database images and poses (see module doc)."""
    try:
        import pycolmap
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("the SfM baseline needs pycolmap: pip install 'cloudvision-vps[mapping]'") from exc

    from cloudvision_vps.mapstore.format import MapData

    cfg = config
    imgs = images_rgb if images_rgb is not None else [
        decode_image(im.data, f"map image {im.name}") for im in map_data.images]
    cams: list[Camera] = [im.camera for im in map_data.images]
    poses: list[Pose] = [im.T_map_cam for im in map_data.images]
    names = [im.name for im in map_data.images]
    feats = [extract_sift(rgb, cfg.max_keypoints) for rgb in imgs]
    pairs = select_pairs(poses, cfg)
    with tempfile.TemporaryDirectory(prefix="cloudvision-sfm-") as tmp:
        tmp = Path(tmp)
        image_dir = tmp / "images"
        image_dir.mkdir()
        for im in map_data.images:  # COLMAP reads them for the point colours
            (image_dir / im.name).write_bytes(im.data)
        # ---- 1. known poses; 2. keypoints
        rec = _known_pose_model(pycolmap, cams, poses, names)
        db = _database(pycolmap, tmp / "database.db", rec)
        for i, f in enumerate(feats, start=1):
            db.write_keypoints(i, (f.keypoints + 0.5).astype(np.float32))
        # ---- 3. pairs; 4. matches verified against the known poses
        num_matches = num_verified = 0
        for i, j in pairs:
            m = match_mutual_ratio(feats[i].descriptors, feats[j].descriptors, cfg.ratio)
            if len(m) == 0:
                continue
            uv_i = undistort_pixels(cams[i], feats[i].keypoints[m[:, 0]])
            uv_j = undistort_pixels(cams[j], feats[j].keypoints[m[:, 1]])
            F = _fundamental(poses[i], cams[i].K, poses[j], cams[j].K)
            inliers = m[_sampson(uv_i, uv_j, F) <= cfg.epipolar_px].astype(np.uint32)
            db.write_matches(i + 1, j + 1, m.astype(np.uint32))
            tvg = pycolmap.TwoViewGeometry()
            tvg.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            tvg.inlier_matches = inliers
            db.write_two_view_geometry(i + 1, j + 1, tvg)
            num_matches += len(m)
            num_verified += len(inliers)
        db.close()
        # ---- 5. COLMAP's triangulation with known poses
        options = pycolmap.IncrementalPipelineOptions()
        options.triangulation.min_angle = cfg.min_angle_deg
        options.triangulation.merge_max_reproj_error = cfg.max_reproj_px
        options.triangulation.complete_max_reproj_error = cfg.max_reproj_px
        options.mapper.filter_max_reproj_error = cfg.max_reproj_px
        options.mapper.filter_min_tri_angle = cfg.min_angle_deg
        options.num_threads = 2
        (tmp / "sparse").mkdir()
        rec = pycolmap.triangulate_points(rec, tmp / "database.db", image_dir, tmp / "sparse",
                                          options=options, refine_intrinsics=False)
    _check_poses_kept(rec, poses)
    P, colors, rows = [], [], [[] for _ in imgs]
    for p in rec.points3D.values():
        seen = sorted({el.image_id - 1 for el in p.track.elements})
        if len(seen) < cfg.min_track:
            continue
        for im in seen:
            rows[im].append(len(P))
        P.append(p.xyz)
        colors.append(p.color)
    P = np.asarray(P, dtype=np.float32).reshape(-1, 3)
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
    indices = np.array([p for r in rows for p in r], dtype=np.int32)
    meta = {
        "source": "sfm-triangulation", "parent_source": map_data.metadata.get("source"),
        "build": {"triangulator": f"pycolmap {pycolmap.__version__} triangulate_points",
                  "pairs": len(pairs), "matches": num_matches, "verified_matches": num_verified,
                  **asdict(cfg)},
    }
    log.info("SfM map: %d images, %d pairs, %d verified matches, %d points", len(imgs),
             len(pairs), num_verified, len(P))
    return MapData(points=P, images=list(map_data.images), covis_indptr=indptr,
                   covis_indices=indices, colors=np.asarray(colors, np.uint8).reshape(-1, 3),
                   metadata=meta)


def _check_poses_kept(rec, poses: Sequence[Pose], tol_m: float = 1e-6) -> None:
    """The triangulator must not move the known poses (the map frame is theirs)."""
    for image_id, image in rec.images.items():
        T_cam_map = poses[image_id - 1].inverse()
        t = np.asarray(image.cam_from_world().translation)
        if not np.allclose(t, T_cam_map.t, atol=tol_m):
            raise RuntimeError(f"COLMAP moved the known pose of {image.name}: {t} != {T_cam_map.t}")
