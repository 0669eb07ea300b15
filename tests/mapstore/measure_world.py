"""Measurements on the synthetic world (not a test: run by hand, numbers go in the report).

    python tests/mapstore/measure_world.py WORLD_DIR [--kiss]

1. LiDAR map from WORLD/scout (given poses): size, time; co-visibility precision / recall of
   the database images (every 5th frame) against ray-cast truth: a point is truly visible
   when it projects inside the image and its depth matches Scene.render_depth at its pixel
   within 3 cm, or (the stricter geometric truth) the ray to it is unobstructed.
2. --kiss: kiss-icp trajectory error against the true poses.
3. RGB-D maps from WORLD/scout_rgbd: exact depth, then Kinect-like depth (flying pixels at
   discontinuities + depth-dependent noise), each raw / with the flying-pixel filter (2 %, 1 %);
   distance of map points to the true mesh and the signed bias along the viewing direction.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from cloudvision_vps.mapstore.build import BuildOptions, build_map
from cloudvision_vps.mapstore.readers import read_recording
from cloudvision_vps.world import load_scene


def covis_scores(m, scene, tol=0.03):
    out = {"depth": [0, 0, 0], "ray": [0, 0, 0]}
    for i, im in enumerate(m.images):
        est = np.zeros(m.num_points, bool)
        est[m.covisible(i)] = True
        pc = im.T_map_cam.inverse().transform(m.points)
        uv, ok = im.camera.project(pc)
        depth = scene.render_depth(im.camera, im.T_map_cam)
        u = np.clip(np.rint(uv[:, 0]).astype(int), 0, im.camera.width - 1)
        v = np.clip(np.rint(uv[:, 1]).astype(int), 0, im.camera.height - 1)
        t_depth = ok & (np.abs(depth[v, u] - pc[:, 2]) < tol)
        d = m.points.astype(np.float64) - im.T_map_cam.t
        rng = np.linalg.norm(d, axis=1)
        idx = np.flatnonzero(ok)
        hit = np.full(m.num_points, np.inf)
        hit[idx] = scene.cast(np.repeat(im.T_map_cam.t[None], len(idx), 0), d[idx] / rng[idx, None])["t"]
        t_ray = ok & (hit > rng - tol)
        for k, t in (("depth", t_depth), ("ray", t_ray)):
            out[k][0] += int(np.sum(est & t))
            out[k][1] += int(np.sum(est & ~t))
            out[k][2] += int(np.sum(~est & t))
    return {k: (tp / (tp + fp), tp / (tp + fn)) for k, (tp, fp, fn) in out.items()}


def kinect_like(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Flying pixels at discontinuities (a random mix of the pixel and its farthest/nearest
    neighbour) and noise sigma = 1.2 mm + 1.9 mm (z - 0.4)^2 (Nguyen et al. 2012)."""
    d = depth.astype(np.float64).copy()
    pad = np.pad(d, 1, mode="edge")
    H, W = d.shape
    nbs = np.stack([pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    far, near = nbs.max(0), np.where(nbs > 0, nbs, np.inf).min(0)
    edge = (d > 0) & ((far - d > 0.05 * d) | (d - near > 0.05 * d))
    a = rng.uniform(0.2, 0.8, d.shape)
    other = np.where(far - d > d - near, far, near)
    d = np.where(edge, a * d + (1 - a) * other, d)
    sigma = 0.0012 + 0.0019 * (d - 0.4) ** 2
    d = np.where(d > 0, d + rng.normal(0, 1, d.shape) * sigma, 0)
    return d.astype(np.float32)


def depth_bias(m, rec, scene, idx):
    """Distances to the mesh and the signed along-ray bias (negative: in front of the surface)
    of the map points seen by the database images."""
    dist = scene.distance(m.points)
    bias = []
    for i, im in enumerate(m.images):
        pc = im.T_map_cam.inverse().transform(m.points[m.covisible(i)])
        uv, ok = im.camera.project(pc)
        depth = scene.render_depth(im.camera, im.T_map_cam)
        u = np.clip(np.rint(uv[ok, 0]).astype(int), 0, im.camera.width - 1)
        v = np.clip(np.rint(uv[ok, 1]).astype(int), 0, im.camera.height - 1)
        dz = pc[ok, 2] - depth[v, u]
        bias.append(dz[(depth[v, u] > 0) & (np.abs(dz) < 0.3)])
    b = np.concatenate(bias)
    # what a localizer sees: the map rendered with a nearest-point z-buffer vs the true depth
    zb = []
    for im in m.images:
        pc = im.T_map_cam.inverse().transform(m.points)
        uv, ok = im.camera.project(pc)
        u = np.rint(uv[ok, 0]).astype(int).clip(0, im.camera.width - 1)
        v = np.rint(uv[ok, 1]).astype(int).clip(0, im.camera.height - 1)
        buf = np.full(im.camera.width * im.camera.height, np.inf)
        np.minimum.at(buf, v * im.camera.width + u, pc[ok, 2])
        true = scene.render_depth(im.camera, im.T_map_cam).reshape(-1)
        sel = np.isfinite(buf) & (true > 0) & (np.abs(buf - true) < 0.3)
        zb.append(buf[sel] - true[sel])
    zb = np.concatenate(zb)
    return {"zbuf_bias_median_mm": 1e3 * np.median(zb), "zbuf_bias_mean_mm": 1e3 * zb.mean(),
            "points": m.num_points, "dist_median_mm": 1e3 * np.median(dist),
            "dist_mean_mm": 1e3 * dist.mean(), "dist_p90_mm": 1e3 * np.percentile(dist, 90),
            "bias_mean_mm": 1e3 * b.mean(), "bias_median_mm": 1e3 * np.median(b),
            "frac_in_front_2cm": float(np.mean(b < -0.02))}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("world")
    ap.add_argument("--kiss", action="store_true")
    a = ap.parse_args()
    world = Path(a.world)
    scene = load_scene(world)

    rec = read_recording(world / "scout", "kitti")
    opt = BuildOptions(every=5)
    t = time.perf_counter()
    m = build_map(rec, opt)
    print(f"[lidar] {len(rec)} frames -> {m.num_points} points, {m.num_images} db images, "
          f"{time.perf_counter() - t:.1f} s; stats {opt.stats}")
    d = scene.distance(m.points)
    print(f"[lidar] distance to mesh: median {1e3 * np.median(d):.1f} mm, p90 {1e3 * np.percentile(d, 90):.1f} mm")
    for k, (p, r) in covis_scores(m, scene).items():
        print(f"[covis] truth={k}: precision {p:.3f} recall {r:.3f}")

    if a.kiss:
        from cloudvision_vps.mapstore.build.poses import trajectory_errors

        t = time.perf_counter()
        mk = build_map(rec, BuildOptions(poses="kiss-icp", every=1))
        err = trajectory_errors([im.T_map_cam for im in mk.images], [f.T_world_cam for f in rec.frames])
        print(f"[kiss-icp] {time.perf_counter() - t:.1f} s; {err}")

    rgbd = read_recording(world / "scout_rgbd", "7scenes")
    noisy = replace(rgbd, frames=[
        replace(f, depth=replace(f.depth, load=lambda f=f, s=k: kinect_like(
            f.depth.load(), np.random.default_rng(s)))) for k, f in enumerate(rgbd.frames)])
    runs = [("exact", rgbd, "raw v1cm", BuildOptions(every=5, flying_threshold=None)),
            ("exact", rgbd, "filter2% v1cm", BuildOptions(every=5))]
    for label, o in (("raw v1cm", BuildOptions(every=5, flying_threshold=None)),
                     ("filter2% v1cm", BuildOptions(every=5)),
                     ("raw v2cm", BuildOptions(every=5, flying_threshold=None, voxel=0.02)),
                     ("filter2% v2cm", BuildOptions(every=5, voxel=0.02)),
                     ("filter1% v2cm", BuildOptions(every=5, voxel=0.02, flying_threshold=0.01)),
                     ("filter2% v3cm", BuildOptions(every=5, voxel=0.03))):
        runs.append(("kinect-like", noisy, label, o))
    for name, r, label, o in runs:
        if True:
            t = time.perf_counter()
            mm = build_map(r, o)
            s = depth_bias(mm, r, scene, None)
            print(f"[rgbd {name:11s} {label:13s}] {time.perf_counter() - t:5.1f} s " +
                  " ".join(f"{k} {v:.3g}" for k, v in s.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
