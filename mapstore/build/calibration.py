"""Calibration refinement of the database camera against the map (database images + map only,
never queries).

What it estimates: the colour camera of the database images (``fx, fy, cx, cy, k1, k2`` by
default, OpenCV distortion; ``p1, p2, k3`` on request) and one extrinsic correction ``Delta``
shared by all database images, ``T_map_cam_new = T_map_cam @ Delta``: the error of the
camera-to-depth (RGB-D) or camera-to-LiDAR extrinsic, which moves the images but not the map
points (those were placed through the range sensor). For a depth recording the corrected
extrinsic is ``T_cam_depth_new = Delta^-1 @ T_cam_depth``, for LiDAR ``T_cam_lidar_new =
Delta^-1 @ T_cam_lidar``.

How: SIFT tracks over co-visible database images (``calib_tracks``), each track's 3-D point
started on the map (the map depth under its keypoints) and held to the plane of the map points
around it, then a joint robust least squares over all database images (``calib_solve``) in
rounds that drop observations beyond a shrinking gate.

When it is kept (``apply="auto"``, the map build's default): every ``holdout``-th database
image is held out; the camera is fitted on the others, and the held-out images' reprojection
error (their keypoints against the track points fitted without them) is measured with the
recorded calibration and with the fitted one. The refinement is kept when the held-out median
error falls by at least ``margin`` (10 %) over at least ``min_holdout`` observations; it is then
refitted on all database images. ``apply=True`` keeps it regardless, ``False`` only reports.
"""
from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, so3_exp

from .calib_solve import INTR, NG, Problem, camera_of, fit_planes, intrinsics_of, solve
from .calib_tracks import Tracks, database_tracks

log = logging.getLogger(__name__)

DEFAULT_FREE = ("fx", "fy", "cx", "cy", "k1", "k2")
GATES_PX = (25.0, 8.0, 4.0)


def camera_difference_px(cam_a: Camera, cam_b: Camera, R_b_a: np.ndarray | None = None,
                         step: int = 16) -> dict:
    """Pixel displacement between two cameras over a grid of ``cam_a``'s image: each pixel's
    ray through ``cam_a``, rotated by ``R_b_a`` (camera a -> b), projected by ``cam_b``."""
    u, v = np.meshgrid(np.arange(0, cam_a.width, step), np.arange(0, cam_a.height, step))
    uv = np.stack([u.ravel(), v.ravel()], -1).astype(float)
    rays = cam_a.unproject(uv)
    if R_b_a is not None:
        rays = rays @ np.asarray(R_b_a).T
    proj, ok = cam_b.project(rays)
    d = np.linalg.norm(proj[ok] - uv[ok], axis=1)
    return {"mean_px": float(d.mean()), "median_px": float(np.median(d)),
            "max_px": float(d.max()), "p90_px": float(np.percentile(d, 90))}


def _lift(map_data, tracks: Tracks, cam: Camera, max_spread: float = 0.1) -> np.ndarray:
    """Start point of each track (T, 3): the median of its keypoints' rays taken to the map
    depth under them (front-most co-visible points within 3 px); NaN where none lifts or the
    lifts disagree by more than ``max_spread`` metres."""
    from scipy.spatial import cKDTree

    lifted = np.full((len(tracks.image), 3), np.nan)
    for i, im in enumerate(map_data.images):
        sel = np.flatnonzero(tracks.image == i)
        rows = map_data.covisible(i)
        if len(sel) == 0 or len(rows) < 8:
            continue
        Pc = im.T_map_cam.inverse().transform(map_data.points[rows])
        proj, ok = cam.project(Pc)
        proj, z = proj[ok], Pc[ok, 2]
        dist, idx = cKDTree(proj).query(tracks.uv[sel], k=8, distance_upper_bound=3.0)
        zz = np.where(np.isfinite(dist), z[np.minimum(idx, len(z) - 1)], np.inf)
        zmin = zz.min(1)
        front = zz <= (zmin[:, None] * 1.05 + 0.02)
        depth = np.array([np.median(r[f]) if np.isfinite(m) else np.nan
                          for r, f, m in zip(zz, front, zmin)])
        rays = cam.unproject(tracks.uv[sel])
        lifted[sel] = im.T_map_cam.transform(rays * depth[:, None])
    X = np.full((tracks.num_tracks, 3), np.nan)
    order = np.argsort(tracks.track, kind="stable")
    starts = np.searchsorted(tracks.track[order], np.arange(tracks.num_tracks))
    for t, group in enumerate(np.split(order, starts[1:])):
        L = lifted[group]
        L = L[np.isfinite(L[:, 0])]
        if len(L) == 0:
            continue
        med = np.median(L, 0)
        if np.median(np.linalg.norm(L - med, axis=1)) <= max_spread:
            X[t] = med
    return X


class _Fitter:
    """Runs the gated rounds of ``calib_solve.solve`` on a set of observations."""

    def __init__(self, map_data, free, sigma_plane, plane_radius, scale_px):
        from scipy.spatial import cKDTree

        ims = map_data.images
        self.cam0 = ims[0].camera
        T_cam_map = [im.T_map_cam.inverse() for im in ims]
        self.R = np.stack([T.R for T in T_cam_map])
        self.t = np.stack([T.t for T in T_cam_map])
        self.points = map_data.points.astype(np.float64)
        self.tree = cKDTree(self.points)
        self.g0 = np.r_[intrinsics_of(self.cam0), np.zeros(6)]
        self.free = np.array([INTR.index(f) for f in free] + list(range(9, NG)))
        w, h = self.cam0.width, self.cam0.height
        f = self.g0[0]
        self.prior = np.r_[0.1 * f, 0.1 * f, 0.1 * w, 0.1 * h, 1.0, 1.0, 0.05, 0.05, 2.0,
                           [0.1] * 3, [0.2] * 3]
        self.sigma_plane, self.radius, self.scale = sigma_plane, plane_radius, scale_px

    def run(self, tracks: Tracks, mask: np.ndarray, X: np.ndarray, g: np.ndarray,
            free_globals: bool, gates=GATES_PX):
        """Fit on the observations ``mask`` of ``tracks`` whose track has a start point.
        -> (g, X (num_tracks, 3), NaN for the tracks not fitted), per-observation error (inf
        where not fitted), the observations kept by the last gate)."""
        keep = mask & np.isfinite(X[tracks.track, 0])
        X = X.copy()
        for gate in gates:
            obs = np.flatnonzero(keep)
            cnt = np.bincount(tracks.track[obs], minlength=tracks.num_tracks)
            obs = obs[cnt[tracks.track[obs]] >= 2]
            if len(obs) == 0:
                raise ValueError("no feature track left within the gate: cannot refine")
            ids, local = np.unique(tracks.track[obs], return_inverse=True)
            P, N = fit_planes(self.tree, self.points, X[ids], self.radius)
            pb = Problem(self.R, self.t, tracks.image[obs], local.ravel(), tracks.uv[obs], P, N, g,
                         self.free if free_globals else np.zeros(0, int), self.sigma_plane, self.prior)
            g, Xs, e = solve(pb, g, X[ids], self.scale)
            X[:] = np.nan
            X[ids] = Xs
            err = np.full(len(tracks.image), np.inf)
            err[obs] = e
            keep = err < gate
        return g, X, err, keep

    def errors(self, tracks: Tracks, mask: np.ndarray, X: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Pixel error of the observations ``mask`` given fixed points and parameters (NaN
        elsewhere and where the track has no point)."""
        obs = np.flatnonzero(mask & np.isfinite(X[tracks.track, 0]))
        pb = Problem(self.R, self.t, tracks.image[obs], tracks.track[obs], tracks.uv[obs],
                     np.zeros((0, 3)), np.zeros((0, 3)), g, np.zeros(0, int), 1.0, self.prior)
        e = np.full(len(tracks.image), np.nan)
        e[obs] = np.linalg.norm(pb.predict(g, X) - pb.uv, axis=1)
        return e


def refine_calibration(
    map_data, apply="auto", free=DEFAULT_FREE, holdout: int = 5, margin: float = 0.10,
    min_holdout: int = 50, max_features: int = 2000, max_tracks: int = 8000, pairs_per_image: int = 5,
    sigma_plane: float | None = None, scale_px: float = 1.5, progress: bool = False,
) -> dict:
    """Estimate the database camera and extrinsic correction; write them into ``map_data``
    when ``apply`` is True, or when it is "auto" and the held-out error fell (see the module
    doc). -> report (JSON-able), also stored as ``metadata["calibration_refinement"]``."""
    t0, c0 = time.perf_counter(), time.process_time()
    ims = map_data.images
    if len(ims) < 3:
        raise ValueError("calibration refinement needs at least three database images")
    cam0 = ims[0].camera
    if any(im.camera != cam0 for im in ims):
        raise ValueError("calibration refinement needs one camera for all database images")
    bad = set(free) - set(INTR)
    if bad:
        raise ValueError(f"unknown camera parameter(s) {sorted(bad)}; valid: {list(INTR)}")
    voxel = (map_data.metadata.get("build") or {}).get("voxel_used") or 0.02
    sigma = sigma_plane or 0.1 * voxel
    fit = _Fitter(map_data, free, sigma, max(3 * voxel, 0.05), scale_px)
    tracks = database_tracks(map_data, max_features, pairs_per_image)
    if tracks.num_tracks > max_tracks:  # keep the longest tracks (bounded run time)
        length = np.bincount(tracks.track)
        top = np.argsort(-length, kind="stable")[:max_tracks]
        tracks = tracks.subset(np.isin(tracks.track, top))
    X0 = _lift(map_data, tracks, cam0)
    n_lifted = int(np.isfinite(X0[:, 0]).sum())
    log.info("calibration: %d of %d tracks lift onto the map", n_lifted, tracks.num_tracks)
    n = len(ims)
    held = (np.arange(n) % holdout == holdout // 2) if holdout else np.zeros(n, bool)
    held_obs = held[tracks.image]
    g0 = fit.g0.copy()
    _, Xb, eb, kb = fit.run(tracks, ~held_obs, X0, g0, free_globals=False)
    g1, Xa, ea, ka = fit.run(tracks, ~held_obs, X0, g0, free_globals=True)
    hb, ha = fit.errors(tracks, held_obs, Xb, g0), fit.errors(tracks, held_obs, Xa, g1)
    both = np.isfinite(hb) & np.isfinite(ha)
    med_b = float(np.median(hb[both])) if both.any() else float("nan")
    med_a = float(np.median(ha[both])) if both.any() else float("nan")
    helps = bool(both.sum() >= min_holdout and med_a <= (1 - margin) * med_b)
    do_apply = helps if apply == "auto" else bool(apply)
    g, err, keep = g1, ea, ka
    if do_apply and held.any():  # refit on every database image, from the training fit
        Xs = np.where(np.isfinite(Xa[:, :1]), Xa, X0)
        g, _, err, keep = fit.run(tracks, np.ones(len(tracks.image), bool), Xs, g1,
                                  free_globals=True, gates=GATES_PX[-1:])
    Rd, d = so3_exp(g[9:12]), g[12:15]
    D = Pose(Rd, d)
    cam1 = camera_of(g[:9], cam0.width, cam0.height)
    report = {
        "applied": do_apply, "mode": str(apply), "helps": helps,
        "rule": f"held-out median reprojection error falls by >= {margin:.0%} over >= {min_holdout} "
                f"observations (every {holdout}-th database image held out)",
        "holdout_median_before_px": med_b, "holdout_median_after_px": med_a,
        "holdout_observations": int(both.sum()),
        "train_median_before_px": float(np.median(eb[kb])) if kb.any() else None,
        "train_median_after_px": float(np.median(ea[ka])) if ka.any() else None,
        "final_median_px": float(np.median(err[keep])) if keep.any() else None,
        "final_observations": int(keep.sum()), "tracks": int(tracks.num_tracks),
        "tracks_lifted": n_lifted, "pairs": int(tracks.num_pairs),
        "camera_before": cam0.to_dict(), "camera_after": cam1.to_dict(),
        "free": list(free) + ["extrinsic"],
        "Delta_T_cam_old_cam_new": D.matrix().tolist(),
        "delta_t_m": float(np.linalg.norm(d)), "delta_r_deg": float(np.degrees(np.linalg.norm(g[9:12]))),
        "camera_change": camera_difference_px(cam0, cam1),
        "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
    }
    log.info("calibration refinement %s: held-out median %.2f -> %.2f px (%d obs), camera %s, "
             "extrinsic correction %.1f mm / %.2f deg, %.0f s (cpu %.0f s)",
             "applied" if do_apply else "not applied", med_b, med_a, int(both.sum()),
             np.round(cam1.params, 4).tolist(), 1000 * report["delta_t_m"], report["delta_r_deg"],
             report["wall_s"], report["cpu_s"])
    if do_apply:
        map_data.images = [replace(im, camera=cam1, T_map_cam=im.T_map_cam @ D) for im in ims]
    map_data.metadata = {**map_data.metadata, "calibration_refinement": report}
    return report
