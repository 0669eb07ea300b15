"""Moving objects out of LiDAR maps: free-space carving along the scan rays.

A map point is on something that moved when other scans see THROUGH it: a LiDAR ray crosses
the point's surface patch (a disc of radius ``disc`` in its tangent plane) and returns from
well beyond it. Static surfaces are never crossed -- a ray stops at the first surface it
meets -- so a point crossed by ``min_through`` scans, and by at least ``ratio`` of the scans
that test it (crossing or hitting it), is dynamic. Every scan of the recording tests every
map point within ``max_range``, whatever its time, so objects that move WITH the scout (a cart
ahead, a person beside: never seen through while they are there) are removed by the scans from
before they came and after they left, which see through the place they occupied.

The test per (point p with unit normal n, scan ray d with range r, sensor at the origin):
the ray meets p's tangent plane at lambda = n.p / n.d; when |lambda d - p| < disc, the ray
passed through p's patch, and

- r > lambda + tol / |n.d|: the return lies beyond the patch by more than ``tol`` along the
  normal -> the scan sees through p;
- |r - lambda| |n.d| <= tol: the return is on the patch -> the scan hits p.

Then region growing: a point hit by at most ``grow_max_hits`` scans joins when most of its
neighbours are dynamic -- the stretch of a trail that no scan could see through (where a cart
that led the scout was when the recording ended); static surfaces are hit by many scans.

Measuring the tolerance along the normal makes grazing rays harmless: a ray that skims the
floor and lands a metre further on is still within a few centimetres of the floor plane.
Candidate rays: per scan a range image over (azimuth, elevation) bins filled column-wise with
the nearest return above and below each bin, so any beam layout works (VLP-16 .. HDL-64).

Co-visibility follows with ``occluded_in_own_scan``: a database image should not list map
points that its own scan saw hidden behind a mover at that time.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from cloudvision_vps.geometry import Pose

log = logging.getLogger(__name__)


@dataclass
class DynamicOptions:
    max_range: float = 20.0      # m: map points farther from a scan are not tested by it
    disc: float | None = None    # m: patch radius (None: 0.8 x voxel)
    tol: float = 0.12            # m along the normal: "beyond" / "on" the patch
    min_through: int = 1         # scans that see through a point before it is dynamic
    ratio: float = 0.3           # ... and at least this fraction of the scans that test it
    az_step_deg: float | None = None  # range-image bins (None: the first scan's azimuth step)
    el_step_deg: float = 0.1
    scan_step: int = 1           # test with every N-th scan
    normal_radius: float | None = None  # m (None: 3 x voxel)
    grow_max_hits: int = 2       # region growing into points hit by at most this many scans
    grow_steps: int = 4          # ... over at most this many voxel rings (0: off)


def estimate_normals(points: np.ndarray, radius: float, max_nn: int = 24) -> np.ndarray:
    """(N, 3) unit normals (unoriented) by local PCA (open3d)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    return np.asarray(pcd.normals, np.float64)


class RangeImage:
    """One scan in its sensor frame: for a direction, the nearest returns above and below."""

    def __init__(self, scan: np.ndarray, az_step_deg: float, el_step_deg: float):
        p = np.asarray(scan, np.float64)
        self.r = np.linalg.norm(p, axis=1)
        ok = self.r > 1e-6
        self.p, self.r = p[ok], self.r[ok]
        self.d = self.p / self.r[:, None]
        self.da, self.de = np.deg2rad(az_step_deg), np.deg2rad(el_step_deg)
        self.n_az = int(np.ceil(2 * np.pi / self.da))
        el = np.arcsin(np.clip(self.d[:, 2], -1, 1))
        self.el0 = float(el.min()) if len(el) else 0.0
        self.n_el = int((el.max() - self.el0) / self.de) + 1 if len(el) else 1
        top = max(abs(self.el0), abs(float(el.max())) if len(el) else 0.0) + self.de
        self.sin2_fov = float(np.sin(min(top, np.pi / 2)) ** 2)   # |sin(elevation)|^2 bound
        ia, ie = self._bins(self.d)
        img = np.full((self.n_el, self.n_az), -1, np.int64)
        img[ie, ia] = np.arange(len(self.r))
        # nearest filled bin at or below (down) / at or above (up) in each azimuth column
        rows = np.where(img >= 0, np.arange(self.n_el)[:, None], -1)
        below = np.maximum.accumulate(rows, axis=0)
        rows_up = np.where(img >= 0, np.arange(self.n_el)[:, None], self.n_el)
        above = np.minimum.accumulate(rows_up[::-1], axis=0)[::-1]
        col = np.arange(self.n_az)[None, :]
        self.below = np.where(below >= 0, img[np.clip(below, 0, None), col], -1)
        self.above = np.where(above < self.n_el, img[np.clip(above, None, self.n_el - 1), col], -1)

    def _bins(self, d: np.ndarray):
        az = np.arctan2(d[:, 1], d[:, 0])
        el = np.arcsin(np.clip(d[:, 2], -1, 1))
        ia = np.clip(((az + np.pi) / self.da).astype(np.int64), 0, self.n_az - 1)
        ie = ((el - self.el0) / self.de).astype(np.int64)
        return ia, ie

    def candidates(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit directions (K, 3) -> (in_fov (K,) bool, ray ids below (K,), above (K,); -1: none)."""
        ia, ie = self._bins(d)
        inside = (ie >= 0) & (ie < self.n_el)
        ie = np.clip(ie, 0, self.n_el - 1)
        return inside, np.where(inside, self.below[ie, ia], -1), np.where(inside, self.above[ie, ia], -1)


def azimuth_step_deg(scan: np.ndarray) -> float:
    """The azimuth step of a spinning LiDAR scan (N, 3): the median gap between neighbouring
    returns of its most populated beam (elevation ring), clamped to [0.05, 2] degrees."""
    p = np.asarray(scan, np.float64)
    r = np.linalg.norm(p, axis=1)
    p = p[r > 1e-6]
    if len(p) < 10:
        return 0.2
    el = np.round(np.rad2deg(np.arcsin(np.clip(p[:, 2] / np.linalg.norm(p, axis=1), -1, 1))) / 0.05)
    vals, cnt = np.unique(el, return_counts=True)
    ring = p[el == vals[np.argmax(cnt)]]
    az = np.sort(np.rad2deg(np.arctan2(ring[:, 1], ring[:, 0])))
    gaps = np.diff(az)
    gaps = gaps[gaps > 1e-4]
    return float(np.clip(np.median(gaps), 0.05, 2.0)) if len(gaps) else 0.2


def _patch_test(img: RangeImage, ray: np.ndarray, p: np.ndarray, n: np.ndarray, disc: float,
                tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> (through, hit, tested) (K,) bool for points p (K, 3), normals n (K, 3) (sensor frame)
    against ray ids ``ray`` (K,) (-1: no ray)."""
    ok = ray >= 0
    rid = np.where(ok, ray, 0)
    d, r = img.d[rid], img.r[rid]
    nd = np.einsum("ij,ij->i", n, d)
    good = ok & (np.abs(nd) > 1e-3)
    lam = np.einsum("ij,ij->i", n, p) / np.where(good, nd, 1.0)
    c = lam[:, None] * d - p
    near = good & (lam > 0) & (np.einsum("ij,ij->i", c, c) < disc * disc)
    gap = (r - lam) * np.abs(nd)                         # return's distance beyond the plane
    return near & (gap > tol), near & (np.abs(gap) <= tol), near


def _grow(tree, P: np.ndarray, dynamic: np.ndarray, weak: np.ndarray, radius: float,
          steps: int, k: int = 16) -> np.ndarray:
    """Region growing: a point that few scans hit (``weak``) joins the dynamic points when
    most of its neighbours within ``radius`` are dynamic (the part of a mover's trail that no
    scan could see through, e.g. where a cart ahead of the scout was when the run ended).
    Only weak points next to the current dynamic ones are examined, ring by ring."""
    from scipy.spatial import cKDTree

    dyn = dynamic.copy()
    frontier = np.flatnonzero(dyn)
    for _ in range(steps):
        cand = np.flatnonzero(weak & ~dyn)
        if cand.size == 0 or frontier.size == 0:
            break
        d, _ = cKDTree(P[frontier]).query(P[cand], k=1, distance_upper_bound=radius)
        cand = cand[np.isfinite(d)]
        if cand.size == 0:
            break
        _, nb = tree.query(P[cand], k=k + 1, distance_upper_bound=radius)
        nb = nb[:, 1:]
        valid = nb < len(P)
        n_dyn = np.where(valid, dyn[np.minimum(nb, len(P) - 1)], False).sum(1)
        join = (valid.sum(1) >= 3) & (n_dyn * 2 > valid.sum(1))
        if not join.any():
            break
        frontier = cand[join]
        dyn[frontier] = True
    return dyn


def find_dynamic(points: np.ndarray, scans: Sequence[Callable[[], np.ndarray]],
                 T_world_lidar: Sequence[Pose], voxel: float, options: DynamicOptions | None = None,
                 progress: bool = False) -> tuple[np.ndarray, dict]:
    """Which map points (N, 3) (world frame) lie on things that moved: -> (dynamic (N,) bool,
    stats). ``scans[i]()`` -> (M, 3) points of scan i in its sensor frame, at ``T_world_lidar[i]``."""
    from scipy.spatial import cKDTree

    opt = options or DynamicOptions()
    t0 = time.perf_counter()
    P = np.asarray(points, np.float64)
    N = len(P)
    disc = opt.disc or 0.8 * voxel
    normals = estimate_normals(P, opt.normal_radius or 3.0 * voxel)
    tree = cKDTree(P)
    P32 = P.astype(np.float32)
    if opt.az_step_deg is None and len(scans):
        opt = dataclasses.replace(opt, az_step_deg=azimuth_step_deg(scans[0]()))
    through = np.zeros(N, np.int32)
    hits = np.zeros(N, np.int32)
    idx_scans = range(0, len(scans), max(1, int(opt.scan_step)))
    if progress:
        from tqdm import tqdm

        idx_scans = tqdm(idx_scans, desc="moving objects", unit="scan", leave=False)
    for i in idx_scans:
        T = T_world_lidar[i]
        img = RangeImage(scans[i](), opt.az_step_deg, opt.el_step_deg)
        if len(img.r) == 0:
            continue
        R = T.R
        q = P32 - T.t.astype(np.float32)             # in range, in the vertical field of view
        d2 = np.einsum("ij,ij->i", q, q)
        h = (q @ R[:, 2].astype(np.float32))         # height along the sensor's z axis
        ids = np.flatnonzero((d2 < opt.max_range ** 2) & (d2 > 0.09) & (h * h < d2 * img.sin2_fov))
        if ids.size == 0:
            continue
        p = q[ids].astype(np.float64) @ R            # sensor frame
        n = normals[ids] @ R
        rng = np.linalg.norm(p, axis=1)
        inside, lo, hi = img.candidates(p / rng[:, None])
        ids, p, n, lo, hi = ids[inside], p[inside], n[inside], lo[inside], hi[inside]
        th1, h1, _ = _patch_test(img, lo, p, n, disc, opt.tol)
        th2, h2, _ = _patch_test(img, hi, p, n, disc, opt.tol)
        through[ids] += (th1 | th2)
        hits[ids] += (h1 | h2) & ~(th1 | th2)
    dynamic = (through >= opt.min_through) & (through >= opt.ratio * (through + hits))
    seeds = int(dynamic.sum())
    dynamic = _grow(tree, P, dynamic, hits <= opt.grow_max_hits, 2.0 * voxel, opt.grow_steps)
    stats = {"points_in": int(N), "dynamic_removed": int(dynamic.sum()), "seen_through": seeds,
             "scans_used": len(range(0, len(scans), max(1, int(opt.scan_step)))),
             "azimuth_step_deg": round(float(opt.az_step_deg or 0), 4),
             "seen_through_once": int((through > 0).sum()), "time_s": round(time.perf_counter() - t0, 3)}
    log.info("moving objects: %d of %d map points removed: %d seen through (by >= %d scans and by "
             ">= %.0f %% of the scans that test them), %d more next to them and hit by <= %d scans; "
             "%.1f s", stats["dynamic_removed"], N, seeds, opt.min_through, 100 * opt.ratio,
             stats["dynamic_removed"] - seeds, opt.grow_max_hits, stats["time_s"])
    return dynamic, stats


def occluded_in_own_scan(points: np.ndarray, visible: np.ndarray, scan: np.ndarray,
                         T_world_lidar: Pose, options: DynamicOptions | None = None) -> np.ndarray:
    """Of the map points ``visible`` (ids) in a database image, those (bool mask) that the
    image's own scan saw hidden: the nearest rays above and below both return more than
    ``tol`` in front of the point. The map's z-buffer knows the static occluders; this adds
    the movers, which the map no longer holds but the image shows."""
    opt = options or DynamicOptions()
    img = RangeImage(scan, opt.az_step_deg or azimuth_step_deg(scan), opt.el_step_deg)
    if len(img.r) == 0 or len(visible) == 0:
        return np.zeros(len(visible), bool)
    p = (np.asarray(points, np.float64)[visible] - T_world_lidar.t) @ T_world_lidar.R
    rng = np.linalg.norm(p, axis=1)
    inside, lo, hi = img.candidates(p / np.maximum(rng, 1e-9)[:, None])
    both = inside & (lo >= 0) & (hi >= 0)
    lo, hi = np.where(both, lo, 0), np.where(both, hi, 0)
    return both & (img.r[lo] < rng - opt.tol) & (img.r[hi] < rng - opt.tol)


def _voxel_index(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """-> (voxel of each point (N,) int64, first point of each voxel (V,) int64)."""
    q = np.floor(np.asarray(points, np.float64) / voxel).astype(np.int64)
    q -= q.min(axis=0)
    span = q.max(axis=0) + 1
    key = (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    return inv.reshape(-1), first


def remove_dynamic(points: np.ndarray, scans: Sequence, T_world_lidar: Sequence[Pose], voxel: float,
                   options: DynamicOptions | None = None, progress: bool = False) -> tuple[np.ndarray, dict]:
    """Map points (N, 3) built from ``scans`` (``LidarScan`` objects, ``load()`` -> (points,
    intensity) in the sensor frame) -> (keep (N,) bool, stats). Voxel maps are tested point by
    point; raw maps (more points than voxels) voxel by voxel (the voxel centroids)."""
    P = np.asarray(points, np.float64)
    loads = [lambda s=s: s.load()[0] for s in scans]
    vox_of, first = _voxel_index(P, voxel)
    if len(first) == len(P):                     # one point per voxel: test the points
        dyn, stats = find_dynamic(P, loads, T_world_lidar, voxel, options, progress)
    else:
        cnt = np.bincount(vox_of, minlength=len(first)).astype(np.float64)
        cent = np.stack([np.bincount(vox_of, weights=P[:, k], minlength=len(first)) for k in range(3)], -1)
        dyn_c, stats = find_dynamic(cent / cnt[:, None], loads, T_world_lidar, voxel, options, progress)
        dyn = dyn_c[vox_of]
        stats = {**stats, "points_in": int(len(P)), "dynamic_removed": int(dyn.sum()),
                 "tested_voxels": int(len(first))}
    return ~dyn, stats


def filter_covisibility(indptr: np.ndarray, indices: np.ndarray, points: np.ndarray, scans: Sequence,
                        T_world_lidar: Sequence[Pose], voxel: float,
                        options: DynamicOptions | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Drop from each database image's co-visibility row (CSR ``indptr``, ``indices``) the
    points its own scan (``scans[k]``, one per image) saw hidden behind a mover at that time."""
    rows, dropped = [], 0
    for k in range(len(indptr) - 1):
        vis = indices[indptr[k]:indptr[k + 1]]
        occ = occluded_in_own_scan(points, vis, scans[k].load()[0], T_world_lidar[k], options)
        rows.append(vis[~occ])
        dropped += int(occ.sum())
    out = np.zeros_like(indptr)
    out[1:] = np.cumsum([len(r) for r in rows])
    log.info("co-visibility: %d entries dropped (hidden behind movers in the image's own scan)", dropped)
    return out, (np.concatenate(rows).astype(indices.dtype) if rows else indices[:0]), dropped
