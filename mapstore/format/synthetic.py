"""A small synthetic map for tests and demos: ``make_toy_map``.

Points are uniform in a box, pinhole cameras sit on a ring around it looking at its centre
(map frame z up, cameras upright), each image is the points splatted in their colours over a
grey gradient (PNG via numpy + zlib), and co-visibility is "projects into the image, in front".
"""
from __future__ import annotations

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .model import DatabaseImage, MapData, covis_from_rows
from .png import encode_png

BOX_MIN = np.array([-2.0, -2.0, 0.0])
BOX_MAX = np.array([2.0, 2.0, 2.0])


def look_at(center: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> Pose:
    """T_map_cam of an OpenCV camera at ``center`` (3,) looking at ``target`` (3,), image
    up along ``up`` (forward must not be parallel to ``up``)."""
    c, t = np.asarray(center, float), np.asarray(target, float)
    f = (t - c) / np.linalg.norm(t - c)
    right = np.cross(f, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return Pose.from_Rt(np.stack([right, down, f], axis=1), c)


def make_toy_map(
    num_points: int = 500,
    num_images: int = 8,
    seed: int = 0,
    width: int = 64,
    height: int = 48,
    colors: bool = True,
    intensity: bool = True,
) -> MapData:
    """A valid MapData with ``num_points`` points and ``num_images`` PNG images of
    ``width`` x ``height`` pixels (PINHOLE, 60° horizontal field of view); deterministic in
    ``seed``. ``colors``/``intensity`` choose whether the optional arrays are present."""
    if num_points < 0 or num_images < 0:
        raise ValueError(f"num_points and num_images must be >= 0, got {num_points}, {num_images}")
    rng = np.random.default_rng(seed)
    points = rng.uniform(BOX_MIN, BOX_MAX, size=(num_points, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(num_points, 3), dtype=np.uint8)
    f = 0.5 * width / np.tan(np.radians(30.0))
    camera = Camera.pinhole(width, height, f, f, (width - 1) / 2, (height - 1) / 2)
    centre = (BOX_MIN + BOX_MAX) / 2
    images, rows = [], []
    for i in range(num_images):
        a = 2 * np.pi * i / max(num_images, 1) + rng.uniform(-0.1, 0.1)
        eye = centre + np.array([3.2 * np.cos(a), 3.2 * np.sin(a), rng.uniform(0.5, 1.5)])
        T_map_cam = look_at(eye, centre + rng.uniform(-0.3, 0.3, 3))
        p_cam = T_map_cam.inverse().transform(points)
        uv, valid = camera.project(p_cam)
        visible = np.flatnonzero(valid)
        rows.append(visible)
        images.append(DatabaseImage(
            name=f"{i:06d}.png", camera=camera, T_map_cam=T_map_cam,
            data=encode_png(_render(uv[visible], p_cam[visible, 2], rgb[visible], width, height)),
            timestamp=float(i) * 0.1,
        ))
    indptr, indices = covis_from_rows(rows, num_points)
    return MapData(
        points=points, images=images, covis_indptr=indptr, covis_indices=indices,
        colors=rgb if colors else None,
        intensity=rng.uniform(0, 1, num_points).astype(np.float32) if intensity else None,
        metadata={"source": {"kind": "synthetic", "seed": seed},
                  "build": {"num_points": num_points, "num_images": num_images}},
    )


def _render(uv: np.ndarray, depth: np.ndarray, rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8: a vertical grey gradient with 2x2 splats, nearest point on top."""
    img = np.repeat(np.linspace(60, 180, height, dtype=np.uint8)[:, None], width, 1)
    img = np.repeat(img[:, :, None], 3, 2)
    order = np.argsort(-depth)  # far first, near last (overwrites)
    u = np.clip(np.round(uv[order, 0]).astype(int), 0, width - 1)
    v = np.clip(np.round(uv[order, 1]).astype(int), 0, height - 1)
    for du in (0, 1):
        for dv in (0, 1):
            img[np.clip(v + dv, 0, height - 1), np.clip(u + du, 0, width - 1)] = rgb[order]
    return img
