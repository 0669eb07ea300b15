"""A bird's-eye view of a published map: a deterministic subsample of its points and every
database camera pose, as plain JSON for the viewer."""
from __future__ import annotations

from pathlib import Path

import numpy as np

MAX_POINTS_LIMIT = 50_000


def bev_of_map(map_dir: Path, map_id: str, max_points: int) -> dict:
    """The BEV document of the map format v1 folder ``map_dir``.

    -> ``{"map_id", "num_points", "points": [[x, y, z], ...] (at most ``max_points``, metres,
    map frame, rounded to mm), "colors": [[r, g, b], ...] | None, "bounds": {"min", "max"},
    "cameras": [{"name", "T_map_cam": {"translation", "rotation": {x, y, z, w}}, "camera":
    {"model", "width", "height", "params"}}]}``. Raises ValueError on a bad ``max_points``
    and MapFormatError on a broken map.
    """
    from cloudvision_vps.mapstore.format import read_map

    if not 1 <= int(max_points) <= MAX_POINTS_LIMIT:
        raise ValueError(f"max_points must be in [1, {MAX_POINTS_LIMIT}], got {max_points}")
    m = read_map(map_dir, verify=False, load_images=False)
    points = np.asarray(m.points, dtype=np.float32)
    n = len(points)
    if n > max_points:  # evenly spaced over the stored order: deterministic, covers the map
        keep = np.linspace(0, n - 1, int(max_points)).round().astype(np.int64)
    else:
        keep = np.arange(n)
    sub = points[keep]
    colors = None
    if m.colors is not None:
        colors = np.asarray(m.colors, dtype=np.uint8)[keep].tolist()
    cameras = []
    for im in m.images:
        q = im.T_map_cam.quat_xyzw()
        cameras.append({
            "name": im.name,
            "T_map_cam": {"translation": [float(x) for x in im.T_map_cam.t],
                          "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]),
                                       "w": float(q[3])}},
            "camera": {"model": im.camera.model, "width": int(im.camera.width),
                       "height": int(im.camera.height),
                       "params": [float(p) for p in im.camera.params]},
        })
    bounds = None
    if n:
        bounds = {"min": points.min(0).astype(float).tolist(),
                  "max": points.max(0).astype(float).tolist()}
    return {"map_id": map_id, "num_points": int(n),
            "points": np.round(sub.astype(np.float64), 3).tolist(), "colors": colors,
            "bounds": bounds, "cameras": cameras}
