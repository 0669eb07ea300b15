"""Lift 2D keypoints of a database image to 3D through the map (hloc-style, with a depth map
made by z-buffering the map points that image sees).

For each keypoint: the map points that project within ``radius_px`` of it and are not more
than the occlusion tolerance behind the front-most point of the keypoint's neighbourhood give
the depth (their median); the 3D point is the keypoint's ray at that depth. A keypoint with no
such point is not lifted.
"""
from __future__ import annotations

import math

import numpy as np

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.geometry.zbuffer import nearest_points, project_points
from cloudvision_vps.geometry.zbuffer import zbuffer as make_zbuffer


def zbuffer(points_map: np.ndarray, T_map_cam: Pose, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Render the nearest point per pixel (``cloudvision_vps.geometry.zbuffer``).

    points_map (N, 3) float -> (depth (H, W) float64, inf where empty; uv (H, W, 2) float64,
    the sub-pixel projection of the front point at each pixel, NaN where empty).
    """
    p = np.asarray(points_map, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_map must be (N, 3), got {p.shape}")
    H, W = camera.height, camera.width
    uvimg = np.full((H, W, 2), np.nan)
    if len(p) == 0:
        return np.full((H, W), np.inf), uvimg
    uv, z, valid = project_points(p, camera, T_map_cam)
    uv, z = uv[valid], z[valid]
    zb = make_zbuffer(uv, z, camera.size)
    cells, front = nearest_points(zb.cells(uv), z, zb)
    uvimg.reshape(-1, 2)[cells] = uv[front]
    return zb.depth, uvimg


def lift_keypoints(
    keypoints: np.ndarray,
    points_map: np.ndarray,
    T_map_cam: Pose,
    camera: Camera,
    radius_px: float = 1.5,
    occlusion_tol_m: float = 0.03,
    occlusion_tol_rel: float = 0.02,
) -> tuple[np.ndarray, np.ndarray]:
    """keypoints (K, 2) float pixels of the database image -> (xyz_map (K, 3) float64,
    valid (K,) bool). ``points_map`` (N, 3): the map points the image sees (its covis row).

    The occlusion test looks at a window twice the radius: a point is used only if its depth
    is within max(occlusion_tol_m, occlusion_tol_rel * front) of the front-most depth there.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[1] != 2:
        raise ValueError(f"keypoints must be (K, 2), got {kp.shape}")
    out = np.full((len(kp), 3), np.nan)
    valid = np.zeros(len(kp), bool)
    if len(kp) == 0:
        return out, valid
    depth, uvimg = zbuffer(points_map, T_map_cam, camera)
    H, W = depth.shape
    w_occ = int(math.ceil(2 * radius_px))
    offs = np.arange(-w_occ, w_occ + 1)
    dy, dx = np.meshgrid(offs, offs, indexing="ij")
    dx, dy = dx.reshape(-1), dy.reshape(-1)
    cx = np.rint(kp[:, 0]).astype(np.int64)[:, None] + dx[None]
    cy = np.rint(kp[:, 1]).astype(np.int64)[:, None] + dy[None]
    inside = (cx >= 0) & (cx < W) & (cy >= 0) & (cy < H)
    cxc, cyc = np.clip(cx, 0, W - 1), np.clip(cy, 0, H - 1)
    d = np.where(inside, depth[cyc, cxc], np.inf)  # (K, window)
    uv = uvimg[cyc, cxc]  # (K, window, 2)
    front = d.min(axis=1)
    dist = np.linalg.norm(uv - kp[:, None, :], axis=2)
    tol = np.maximum(occlusion_tol_m, occlusion_tol_rel * front)
    use = np.isfinite(d) & (dist <= radius_px) & (d <= (front + tol)[:, None])
    has = use.any(axis=1)
    if not has.any():
        return out, valid
    z = np.nanmedian(np.where(use[has], d[has], np.nan), axis=1)
    rays = camera.unproject(kp[has])  # z = 1
    out[has] = T_map_cam.transform(rays * z[:, None])
    valid[has] = True
    return out, valid
