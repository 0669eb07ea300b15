"""Preview of a generated world: a contact sheet of frames and a bird's-eye view of both
trajectories over the floor plan (a horizontal slice of the mesh at 0.5 m)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .scene import read_ply


def floor_plan_segments(vertices: np.ndarray, triangles: np.ndarray, z: float = 0.5) -> np.ndarray:
    """Intersection of the mesh with the plane at height ``z`` -> (S, 2, 2) float64 segments."""
    P = vertices[triangles].astype(np.float64)             # (T, 3, 3)
    d = P[:, :, 2] - z
    segs = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        cross = (d[:, a] * d[:, b]) < 0
        w = d[:, a] / np.where(cross, d[:, a] - d[:, b], 1.0)
        segs.append((np.where(cross[:, None], P[:, a, :2] + w[:, None] * (P[:, b, :2] - P[:, a, :2]), np.nan)))
    pts = np.stack(segs, 1)                                 # (T, 3 edges, 2)
    ok = np.sum(np.isfinite(pts[:, :, 0]), 1) == 2
    out = [p[np.isfinite(p[:, 0])] for p in pts[ok]]
    return np.array(out).reshape(-1, 2, 2)


def _read_kitti_centres(path: Path) -> np.ndarray:
    M = np.loadtxt(path, ndmin=2)
    if M.shape[1] != 12:
        raise ValueError(f"{path}: expected 12 numbers per line, got {M.shape[1]}")
    return M.reshape(-1, 3, 4)[:, :, 3]


def _read_robot_centres(path: Path) -> np.ndarray:
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    if any(len(r) != 8 for r in rows):
        raise ValueError(f"{path}: expected 'name tx ty tz qx qy qz qw' per line")
    return np.array([[float(x) for x in r[1:4]] for r in rows])


def make_preview(world: Path, out: Path, frames: int = 4) -> Path:
    """Write the preview PNG of the world folder ``world`` to ``out``; returns ``out``."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = Path(world)
    for need in ("scene/mesh.ply", "scout/poses.txt", "robot/poses.txt"):
        if not (world / need).is_file():
            raise FileNotFoundError(f"{world / need}: missing (is {world} a generated world?)")
    scout = sorted((world / "scout" / "image_2").glob("*.png"))
    robot = sorted((world / "robot" / "images").glob("*.png"))
    pick = lambda files: [files[int(i)] for i in np.linspace(0, len(files) - 1, min(frames, len(files)))]
    rows = [pick(scout), pick(robot)]
    V, F = read_ply(world / "scene" / "mesh.ply")
    segs = floor_plan_segments(V, F)
    cs = _read_kitti_centres(world / "scout" / "poses.txt")
    cr = _read_robot_centres(world / "robot" / "poses.txt")

    n = max(len(r) for r in rows)
    fig = plt.figure(figsize=(4 * n, 3.2 * 2 + 6), dpi=90)
    gs = fig.add_gridspec(3, n, height_ratios=[1, 1, 2.2])
    for r, (files, label) in enumerate(zip(rows, ("scout", "robot"))):
        for c, f in enumerate(files):
            ax = fig.add_subplot(gs[r, c])
            ax.imshow(cv2.imread(str(f))[..., ::-1])
            ax.set_title(f"{label} {f.stem}", fontsize=9)
            ax.axis("off")
    ax = fig.add_subplot(gs[2, :])
    for s in segs:
        ax.plot(s[:, 0], s[:, 1], color="0.3", lw=0.8)
    ax.plot(cs[:, 0], cs[:, 1], "-", color="tab:blue", lw=1.5, label=f"scout ({len(cs)} frames)")
    ax.plot(cr[:, 0], cr[:, 1], ".", color="tab:red", ms=2.5, label=f"robot ({len(cr)} queries)")
    ax.plot(cs[:1, 0], cs[:1, 1], "o", color="tab:blue")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{world.name}: floor plan (mesh slice at z = 0.5 m) and trajectories")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
