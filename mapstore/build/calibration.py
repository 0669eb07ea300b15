"""Calibration refinement of the database camera from the recording itself.

Unknowns: one extrinsic correction ``Delta`` shared by all database images
(``T_map_cam_true = T_map_cam @ Delta``, which is what an error in ``T_cam_lidar`` does: the
map points, placed through the LiDAR poses, are unaffected) and the intrinsics (focal lengths;
optionally the principal point).

Observations: SIFT matches between pairs of database images (ratio test + RANSAC on the
fundamental matrix), lifted to 3D through the map: a keypoint's ray meets the plane fitted to
the co-visible map points projecting next to it. The residual is the reprojection error of
that 3D point in the other image, both ways. Robust least squares (scipy, Huber) over the
parameters (Cauchy loss); the outer loop re-selects the planes with the new estimate and
drops the observations whose error exceeds a shrinking gate (``gates_px``): wrong matches on
repetitive texture and rays grazing a plane give errors of hundreds of pixels.

The principal point is off by default: to first order a principal-point shift equals a
rotation of the camera (``d c / f`` radians), so the two trade against each other and noise
leaks into both. Only database images are used, never query images.
"""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

log = logging.getLogger(__name__)


def _gray(data: bytes) -> np.ndarray:
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError("cannot decode a database image")
    return img


def match_pairs(images, pairs, max_features: int = 4000, ratio: float = 0.8):
    """SIFT matches -> list of (i, j, uv_i (K, 2), uv_j (K, 2)) after RANSAC on F."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=max_features)
    feats = {}
    for k in sorted({i for p in pairs for i in p}):
        kp, desc = sift.detectAndCompute(_gray(images[k].data), None)
        feats[k] = (np.array([p.pt for p in kp], np.float64).reshape(-1, 2), desc)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    out = []
    for i, j in pairs:
        (pi, di), (pj, dj) = feats[i], feats[j]
        if di is None or dj is None or len(di) < 8 or len(dj) < 8:
            continue
        knn = bf.knnMatch(di, dj, k=2)
        good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
        if len(good) < 15:
            continue
        a = pi[[m.queryIdx for m in good]]
        b = pj[[m.trainIdx for m in good]]
        _, mask = cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, 1.5, 0.999)
        if mask is None:
            continue
        keep = mask.ravel().astype(bool)
        if keep.sum() >= 15:
            out.append((i, j, a[keep], b[keep]))
    return out


def _intrinsics(cam0: Camera, x: np.ndarray, pp: bool) -> np.ndarray:
    """x = (xi (6), focal scale x, focal scale y, cx shift, cy shift); a shared focal keeps
    x[7] == x[6] (the caller ties them)."""
    fx, fy = cam0.fx * (1 + x[6]), cam0.fy * (1 + x[7])
    cx, cy = cam0.c + (x[8:10] if pp else 0.0)
    return np.array([fx, fy, cx, cy])


def _poses(T_map_cams, x):
    D = Pose.exp(x[:6])
    return [T @ D for T in T_map_cams]


def _planes(points, rows, cam: Camera, T: Pose, uv: np.ndarray, k: int = 10, radius: float = 15.0):
    """For each keypoint (K, 2): the plane (X0 (3,), n (3,)) of the co-visible map points
    projecting nearest to it, or NaN when there are too few / they do not form a plane."""
    from scipy.spatial import cKDTree

    P = points[rows].astype(np.float64)
    pc = T.inverse().transform(P)
    proj, ok = cam.project(pc)
    P, proj = P[ok], proj[ok]
    X0 = np.full((len(uv), 3), np.nan)
    N = np.full((len(uv), 3), np.nan)
    if len(P) < k:
        return X0, N
    dist, idx = cKDTree(proj).query(uv, k=k, distance_upper_bound=radius)
    for m in range(len(uv)):
        sel = idx[m][np.isfinite(dist[m])]
        if len(sel) < 5:
            continue
        Q = P[sel]
        c = Q.mean(0)
        _, s, Vt = np.linalg.svd(Q - c)
        if s[2] > 0.3 * s[1] or s[2] / np.sqrt(len(sel)) > 0.02:  # not planar (an edge, a corner)
            continue
        X0[m], N[m] = c, Vt[2]
    return X0, N


def _residuals(x, data, cam0, T_map_cams, pp):
    fx, fy, cx, cy = _intrinsics(cam0, x, pp)
    T = _poses(T_map_cams, x)
    res = []
    for i, j, uv_i, uv_j, X0, N in data:
        Ti, Tj = T[i], T[j]
        ray_c = np.stack([(uv_i[:, 0] - cx) / fx, (uv_i[:, 1] - cy) / fy, np.ones(len(uv_i))], -1)
        ray = ray_c @ Ti.R.T
        s = np.einsum("ij,ij->i", N, X0 - Ti.t) / np.einsum("ij,ij->i", N, ray)
        X = Ti.t + s[:, None] * ray
        pc = (X - Tj.t) @ Tj.R
        z = np.where(pc[:, 2] > 1e-3, pc[:, 2], 1e-3)
        res.append(np.stack([fx * pc[:, 0] / z + cx - uv_j[:, 0], fy * pc[:, 1] / z + cy - uv_j[:, 1]], -1).ravel())
    return np.concatenate(res) if res else np.zeros(0)


def refine_calibration(
    map_data, gaps=(1, 2), principal_point: bool = False, gates_px=(40.0, 15.0, 6.0, 4.0),
    scale_px: float = 1.5, max_features: int = 4000, progress: bool = False, apply: bool = True,
    min_observations: int = 300, separate_focals: bool = False,
) -> dict:
    """Estimate and (``apply``) write into ``map_data`` the corrected database poses and camera.

    All database images must share one pinhole camera. Pairs are images ``gaps`` apart in
    the map's order. -> report: rmse_before_px, rmse_after_px, num_residuals, delta_t_m,
    delta_r_deg, Delta (4x4 list), camera_before, camera_after, applied. With fewer than
    ``min_observations`` lifted matches the estimate is not trusted and not applied (logged).
    The errors before/after are over the same final observations (RMS of the 2-D error of
    those within the first gate before refinement, and medians).
    """
    from scipy.optimize import least_squares

    ims = map_data.images
    if len(ims) < 2:
        raise ValueError("calibration refinement needs at least two database images")
    cam0 = ims[0].camera
    if any(im.camera != cam0 for im in ims) or not cam0.is_pinhole:
        raise ValueError("calibration refinement needs one pinhole camera for all database images")
    n = len(ims)
    pairs = sorted({(i, i + g) for g in gaps for i in range(n - g)})
    matches = match_pairs(ims, pairs, max_features)
    if not matches:
        raise ValueError("no image pair has enough SIFT matches for calibration refinement")
    T0 = [im.T_map_cam for im in ims]
    x = np.zeros(10)
    # one focal scale for fx and fy unless asked (real lenses have square pixels; a free
    # aspect ratio is poorly constrained by short trajectories), principal point on request
    free = np.arange(8) if separate_focals else np.arange(7)
    if principal_point:
        free = np.r_[free, [8, 9]]
    tie = not separate_focals

    def expand(xf):
        xx = x.copy()
        xx[free] = xf
        if tie:
            xx[7] = xx[6]
        return xx
    rows = [map_data.covisible(i) for i in range(n)]
    after = None
    it = enumerate(gates_px)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, total=len(gates_px), desc="calibration", leave=False)
    for rnd, gate in it:
        cam = Camera.pinhole(cam0.width, cam0.height, *_intrinsics(cam0, x, principal_point))
        T = _poses(T0, x)
        data = []
        for i, j, a, b in matches:
            for (p, q, ua, ub) in ((i, j, a, b), (j, i, b, a)):
                X0, N = _planes(map_data.points, rows[p], cam, T[p], ua)
                ok = np.all(np.isfinite(N), axis=1)
                if ok.sum() < 5:
                    continue
                d = (p, q, ua[ok], ub[ok], X0[ok], N[ok])
                e = np.linalg.norm(_residuals(x, [d], cam0, T0, principal_point).reshape(-1, 2), axis=1)
                keep = e < gate
                if keep.sum() >= 5:
                    data.append(tuple(v[keep] if isinstance(v, np.ndarray) else v for v in d))
        if not data:
            raise ValueError("no SIFT match lifts onto the map within the gate: cannot refine")

        def fun(xf):
            return _residuals(expand(xf), data, cam0, T0, principal_point)

        r0 = fun(x[free])
        sol = least_squares(fun, x[free], loss="cauchy", f_scale=scale_px, x_scale="jac")
        x[:] = expand(sol.x)
        r = fun(x[free])
        after = float(np.sqrt(np.mean(r ** 2)))
        log.info("calibration round %d (gate %.0f px): %d observations, rms %.2f -> %.2f px",
                 rnd, gate, r.size // 2, float(np.sqrt(np.mean(r0 ** 2))), after)
    # before / after on the same (final) observations: the recorded calibration vs the refined
    e0 = np.linalg.norm(fun(np.zeros(len(free))).reshape(-1, 2), axis=1)
    e1 = np.linalg.norm(r.reshape(-1, 2), axis=1)
    before = float(np.sqrt(np.mean(e0[e0 < gates_px[0]] ** 2)))
    after = float(np.sqrt(np.mean(e1 ** 2)))
    D = Pose.exp(x[:6])
    cam1 = Camera.pinhole(cam0.width, cam0.height, *_intrinsics(cam0, x, principal_point))
    report = {
        "rmse_before_px": before, "rmse_after_px": after, "num_residuals": int(r.size // 2),
        "median_before_px": float(np.median(e0)), "median_after_px": float(np.median(e1)),
        "gate_px": float(gates_px[-1]),
        "num_pairs": len(matches), "delta_t_m": float(np.linalg.norm(D.t)),
        "delta_r_deg": float(np.degrees(np.linalg.norm(x[3:6]))), "Delta": D.matrix().tolist(),
        "camera_before": cam0.to_dict(), "camera_after": cam1.to_dict(),
        "principal_point": principal_point, "separate_focals": separate_focals,
    }
    report["applied"] = bool(apply and len(e1) >= min_observations)
    if apply and not report["applied"]:
        log.warning("calibration refinement: only %d observations (< %d): not applied",
                    len(e1), min_observations)
    if report["applied"]:
        map_data.images = [replace(im, camera=cam1, T_map_cam=im.T_map_cam @ D) for im in ims]
        map_data.metadata = {**map_data.metadata, "calibration_refinement": report}
    return report
