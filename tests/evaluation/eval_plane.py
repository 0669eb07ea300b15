"""A tiny synthetic problem: a textured plane z = DEPTH in the map frame, seen by cameras at
known poses, rendered exactly with cv2.warpPerspective (the plane-induced homography)."""
from __future__ import annotations

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, so3_exp

W, H = 480, 360
DEPTH = 2.0
CAMERA = Camera.pinhole(W, H, 400.0, 400.0, (W - 1) / 2, (H - 1) / 2)
# The texture is what a camera at the map origin (identity pose) sees, at twice the size so
# that other views stay on the plane.
TEX_SCALE = 2
TEX_CAMERA = Camera.pinhole(W * TEX_SCALE, H * TEX_SCALE, 400.0, 400.0,
                            (W * TEX_SCALE - 1) / 2, (H * TEX_SCALE - 1) / 2)


def texture(seed: int = 0) -> np.ndarray:
    """(H2, W2, 3) uint8: multi-scale blurred noise with blobs (plenty of SIFT keypoints)."""
    import cv2

    rng = np.random.default_rng(seed)
    h, w = TEX_CAMERA.height, TEX_CAMERA.width
    img = np.zeros((h, w, 3), np.float32)
    for sigma, amp in ((1.5, 0.6), (4.0, 1.0), (10.0, 1.0)):
        noise = rng.normal(size=(h, w, 3)).astype(np.float32)
        noise = cv2.GaussianBlur(noise, (0, 0), sigma)
        img += amp * noise / noise.std()
    img = (img - img.min()) / (img.max() - img.min())
    return (255 * img).astype(np.uint8)


def homography(T_map_cam: Pose) -> np.ndarray:
    """Texture pixel -> pixel of a camera at T_map_cam (plane n = (0, 0, 1), n.X = DEPTH)."""
    T = T_map_cam.inverse()
    n = np.array([0.0, 0.0, 1.0])
    return CAMERA.K @ (T.R + np.outer(T.t, n) / DEPTH) @ np.linalg.inv(TEX_CAMERA.K)


def render(tex: np.ndarray, T_map_cam: Pose) -> np.ndarray:
    import cv2

    return cv2.warpPerspective(tex, homography(T_map_cam), (W, H), flags=cv2.INTER_LINEAR)


def plane_points(step: int = 2) -> np.ndarray:
    """(N, 3) float32 map points on the plane, one per ``step`` texture pixels."""
    h, w = TEX_CAMERA.height, TEX_CAMERA.width
    v, u = np.mgrid[0:h:step, 0:w:step]
    uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    return (TEX_CAMERA.unproject(uv) * DEPTH).astype(np.float32)


def pose(rotvec_deg, t) -> Pose:
    return Pose(so3_exp(np.radians(np.asarray(rotvec_deg, dtype=np.float64))), np.asarray(t, float))


DB_POSES = [pose([0, 2, 0], [0.10, 0.0, 0.0]), pose([1, -3, 0], [-0.15, 0.05, 0.05]),
            pose([-2, 0, 1], [0.0, -0.1, 0.1])]
QUERY_POSE = pose([2, -4, 3], [-0.05, 0.08, 0.15])


def make_map(points: np.ndarray | None = None, poses=DB_POSES, seed: int = 0):
    """A MapData of the plane: database images rendered at ``poses``; covis = visible points."""
    import cv2

    from cloudvision_vps.mapstore.format import DatabaseImage, MapData

    tex = texture(seed)
    pts = plane_points() if points is None else points
    images, rows = [], []
    for k, T in enumerate(poses):
        rgb = render(tex, T)
        ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
        assert ok
        images.append(DatabaseImage(f"{k:06d}.png", CAMERA, T, png.tobytes()))
        _, vis = CAMERA.project(T.inverse().transform(pts))
        rows.append(np.flatnonzero(vis).astype(np.int32))
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
    return MapData(points=pts.astype(np.float32), images=images, covis_indptr=indptr,
                   covis_indices=np.concatenate(rows).astype(np.int32), metadata={"source": "plane"}), tex
