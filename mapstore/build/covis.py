"""Co-visibility: for each database image, the map points it really sees.

A point is seen by an image when it is in front of the camera within ``max_range``, projects
inside the image, and is not occluded. Occlusion is tested against a z-buffer at reduced
resolution (``scale``, e.g. 1/4): every point is splatted into the buffer over a square of
(2 r + 1)^2 low-resolution pixels, so that the gaps between map points cannot let hidden points
show through. The splat is as large as the point spacing seen at the point's depth,
``r = round(f * scale * spacing / (2 z))`` (at least ``splat``, at most ``max_splat``): near
points get a wide splat, far points none. A fixed splat would be wrong at grazing angles
(a floor seen from 1.4 m changes depth by ~0.3 m per low-resolution pixel at 5 m, so a
neighbour's splat hides the floor itself). A point is visible when its depth is within
``abs_tol + rel_tol * depth`` of the buffer's depth at its pixel.
The z-buffer is ``cloudvision_vps.geometry.zbuffer`` (cell = 1 / ``scale`` pixels; per splat
size one ``np.minimum.at`` and one min filter).
"""
from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.geometry.zbuffer import zbuffer

log = logging.getLogger(__name__)


def visible_points(
    points: np.ndarray, camera: Camera, T_map_cam: Pose, max_range: float = np.inf,
    min_depth: float = 0.05, scale: float = 0.5, splat: int = 0, rel_tol: float = 0.05,
    abs_tol: float = 0.05, spacing: float | None = 0.05, max_splat: int = 6,
) -> np.ndarray:
    """Ids (K,) int32, sorted, of the points (N, 3) float32 (map frame) visible in one image."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    T = T_map_cam.inverse()
    R = T.R.astype(np.float32)
    t = T.t.astype(np.float32)
    z = p @ R[2] + t[2]
    cand = np.flatnonzero((z > min_depth) & (z < max_range))
    if cand.size == 0:
        return np.zeros(0, np.int32)
    pc = p[cand] @ R.T + t
    if camera.is_pinhole:
        K = camera.K
        zc = pc[:, 2]
        u = (K[0, 0] * pc[:, 0] / zc + K[0, 2])
        v = (K[1, 1] * pc[:, 1] / zc + K[1, 2])
        ok = (u >= -0.5) & (u < camera.width - 0.5) & (v >= -0.5) & (v < camera.height - 0.5)
    else:
        uv, ok = camera.project(pc.astype(np.float64))
        u, v = uv[:, 0], uv[:, 1]
    cand, u, v, zc = cand[ok], u[ok], v[ok], pc[ok, 2]
    if cand.size == 0:
        return np.zeros(0, np.int32)
    zc = zc.astype(np.float32)
    if spacing:
        f_low = 0.5 * (camera.fx + camera.fy) * scale
        r = np.clip(np.rint(f_low * spacing / (2.0 * zc)), splat, max_splat).astype(np.int64)
    else:
        r = np.full(len(zc), splat, np.int64)
    uv = np.stack([u, v], -1)
    zb = zbuffer(uv, zc, camera.size, cell=1.0 / scale, radius=r)
    vis = zc <= zb.lookup(uv) + abs_tol + rel_tol * zc
    return np.sort(cand[vis]).astype(np.int32)


def covisibility(
    points: np.ndarray, cameras: Sequence[Camera], T_map_cams: Sequence[Pose],
    progress: bool = False, **options,
) -> tuple[np.ndarray, np.ndarray]:
    """CSR co-visibility over images: -> (indptr (M + 1,) int64, indices (nnz,) int32).

    points (N, 3) float32 (map frame); one camera and one ``T_map_cam`` per image; ``options``
    go to ``visible_points`` (max_range, scale, splat, rel_tol, abs_tol, min_depth).
    """
    p = np.ascontiguousarray(points, dtype=np.float32)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    if len(cameras) != len(T_map_cams):
        raise ValueError(f"{len(cameras)} cameras for {len(T_map_cams)} poses")
    rows = []
    it = range(len(cameras))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="co-visibility", unit="img", leave=False)
    for i in it:
        rows.append(visible_points(p, cameras[i], T_map_cams[i], **options))
    indptr = np.zeros(len(rows) + 1, np.int64)
    indptr[1:] = np.cumsum([len(r) for r in rows])
    indices = np.concatenate(rows).astype(np.int32) if rows else np.zeros(0, np.int32)
    return indptr, indices
