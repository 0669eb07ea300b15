"""Pictures of maps: a bird's-eye view (points by height, database cameras as arrows) and a
point overlay on a database image (points coloured by depth). matplotlib with the Agg backend."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _bev_basis(map_data) -> np.ndarray:
    """(3, 3) rows (right, forward, up) of the view. 'Up' is the map's z unless the database
    cameras say otherwise (a map in a camera frame, e.g. KITTI's camera 0, has y down): then
    the map axis closest to the cameras' mean up direction (-y of the optical frame)."""
    up = np.array([0.0, 0.0, 1.0])
    if map_data.images:
        u = -np.mean([im.T_map_cam.R[:, 1] for im in map_data.images], axis=0)
        k = int(np.argmax(np.abs(u)))
        up = np.zeros(3)
        up[k] = np.sign(u[k]) or 1.0
    k = int(np.argmax(np.abs(up)))
    a, b = [(1, 2), (2, 0), (0, 1)][k]  # right-handed (a, b, up)
    e1, e2 = np.eye(3)[a], np.eye(3)[b]
    if up[k] < 0:
        e2 = -e2
    return np.stack([e1, e2, up])


def _axis_names(B: np.ndarray) -> list[str]:
    out = []
    for row in B:
        k = int(np.argmax(np.abs(row)))
        out.append(("" if row[k] > 0 else "-") + "xyz"[k])
    return out


def _bev_coordinates(map_data) -> np.ndarray:
    return np.asarray(map_data.points, dtype=np.float64) @ _bev_basis(map_data).T


def bev_png(map_data, out: str | Path, max_points: int = 400_000, dpi: int = 150) -> Path:
    """Bird's-eye view (x-y plane, z = height) of a MapData into a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    p = _bev_coordinates(map_data)
    if len(p) > max_points:
        p = p[np.random.default_rng(0).choice(len(p), max_points, replace=False)]
    fig, ax = plt.subplots(figsize=(8, 8))
    lo, hi = np.percentile(p[:, 2], [2, 98]) if len(p) else (0, 1)
    sc = ax.scatter(p[:, 0], p[:, 1], c=p[:, 2], s=0.3, cmap="viridis", vmin=lo, vmax=hi,
                    linewidths=0, rasterized=True)
    fig.colorbar(sc, ax=ax, shrink=0.7, label="height (m)")
    if map_data.images:
        B = _bev_basis(map_data)
        c = np.array([im.T_map_cam.t for im in map_data.images]) @ B.T
        d = np.array([im.T_map_cam.R[:, 2] for im in map_data.images]) @ B.T  # optical axes
        span = max(float(np.ptp(p[:, :2], axis=0).max()) if len(p) else 1.0, 1e-3)
        L = 0.04 * span
        ax.quiver(c[:, 0], c[:, 1], d[:, 0] * L, d[:, 1] * L, color="red", angles="xy",
                  scale_units="xy", scale=1, width=0.004, label="database cameras")
        ax.plot(c[:, 0], c[:, 1], "r-", lw=0.5, alpha=0.5)
        ax.legend(loc="upper right")
    ax.set_aspect("equal")
    names = _axis_names(_bev_basis(map_data))
    ax.set_xlabel(f"{names[0]} (m)")
    ax.set_ylabel(f"{names[1]} (m)")
    ax.set_title(f"{map_data.num_points} points, {map_data.num_images} database images")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out


def overlay_png(map_data, index: int, out: str | Path, covisible_only: bool = True,
                max_depth: float | None = None, max_points: int = 12_000) -> Path:
    """Project the map points (those co-visible with image ``index``, or all in the frustum)
    onto that database image, coloured by depth."""
    import cv2
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    im = map_data.images[index]
    img = cv2.imdecode(np.frombuffer(im.data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"image {im.name}: cannot decode")
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    pts = map_data.points[map_data.covisible(index)] if covisible_only else map_data.points
    if len(pts) > max_points:  # keep the picture readable: the image must show through
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    pc = im.T_map_cam.inverse().transform(pts)
    uv, ok = im.camera.project(pc)
    if max_depth:
        ok &= pc[:, 2] < max_depth
    h, w = img.shape[:2]
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(img)
    z = pc[ok, 2]
    ax.scatter(uv[ok, 0], uv[ok, 1], c=np.log(np.maximum(z, 1e-3)), s=max(2.0, w / 300) ** 2,
               cmap="jet", linewidths=0, alpha=0.9)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.axis("off")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
