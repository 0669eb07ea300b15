"""Is there a rolling shutter in tum-fr1-rpy's colour images, and how long is its readout? For
each query the engine localizes, the pose is re-estimated from the top half of the image and
from the bottom half separately, starting at the engine's pose: the dense LM on the two finest
levels with only the points projecting into that half, and OpenCV's iterative PnP on only the
keypoint inliers there. A rolling shutter reads the rows one after the other while the camera
turns, so the two halves' rotations differ by ``omega * line_time * row_gap``; the rotation
between the halves (camera frame) is regressed on ``-row_gap * omega`` (omega: the ground
truth's angular velocity, camera frame, central difference over +-10 ms), per axis, for a
line time in s per row. A diagnostic fitted on the ground truth, never a score.

    python bench/tum_row_split.py MAP [--tum ../shared/data/tum-fr1-rpy] [--out rows.json]

MAP: the tum-fr1-rpy map (``cloudvision eval --tum ... --out OUT`` leaves it in
``OUT/maps/tum-full_opencv-*/lidar``), prepared here, or a folder this engine prepared
(``PreparedMap.save``). One engine thread; ~1 s per query. Prints a table and the JSON.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from pathlib import Path

import numpy as np


def _rotation_between(T_a, T_b) -> np.ndarray:
    """log(R_b R_a^T) of two T_cam_map: b's rotation relative to a's, camera frame."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(T_b.matrix()[:3, :3] @ T_a.matrix()[:3, :3].T).as_rotvec()


def _halves(rows: np.ndarray, height: int, min_count: int):
    top, bottom = rows < height / 2, rows >= height / 2
    return (top, bottom) if min(top.sum(), bottom.sum()) >= min_count else None


def split_query(loc, prepared, q) -> dict | None:
    """The engine's pose of one query and its two half-image re-estimates (None: not
    localized)."""
    import cv2

    from cloudvision_vps.geometry import Pose
    from cloudvision_vps.server.engine import lm, retrieve, select
    from cloudvision_vps.server.engine import pipeline as pl
    from cloudvision_vps.server.engine.init import QueryMatches

    img, cam, st = q.load_rgb(), q.camera, loc.stages
    res = loc.localize(prepared, img, cam)
    if res.T_map_cam is None:
        return None
    T = res.T_map_cam.inverse()
    out = {"name": q.name}
    # dense: the points of the two nearest references, split by the row they project to
    near = retrieve.references_near_prior(prepared.camera_centres, res.T_map_cam, pl.ALIGN_REFERENCES,
                                          pl.PRIOR_RADIUS_M, pl.PRIOR_ANGLE_DEG)
    sel = select.select_for_query(select.gather(prepared, [int(i) for i in near]), cam, T, 4096,
                                  np.random.default_rng(0))
    levels = loc._levels(sel, loc.dense(img, cam), prepared)[-pl.LEVELS_FROM_PNP:]
    rows = cam.project(T.transform(sel.xyz))[0][:, 1]
    halves = _halves(rows, cam.height, 30)
    if halves:
        fits = [lm.align(sel.xyz[m], [dataclasses.replace(lv, ref_features=lv.ref_features[m],
                                                         ref_conf=lv.ref_conf[m]) for lv in levels],
                         T, st.lm_options).T_cam_map for m in halves]
        out["dense"] = {"rotation": _rotation_between(*fits).tolist(),
                        "row_gap": float(rows[halves[1]].mean() - rows[halves[0]].mean())}
    # keypoints: the inliers of the engine's pose, split by their row, PnP refined per half
    qm = QueryMatches(st.initializer, img, prepared.keypoints)
    for i in loc._references(prepared, img, None, st)[0]:
        qm.matches(int(i))
    obj, px, _ = qm.consistent(cam, T, st.initializer.threshold_px)
    halves = _halves(px[:, 1], cam.height, 12) if len(px) else None
    if halves and cam.model in ("PINHOLE", "OPENCV", "FULL_OPENCV"):
        fx, fy, cx, cy, *dist = cam.params
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        fits = []
        for m in halves:
            rv, tv = cv2.Rodrigues(T.R)[0], T.t.reshape(3, 1).copy()
            _, rv, tv = cv2.solvePnP(obj[m], px[m], K, np.asarray(dist[:8], float), rv, tv, True,
                                     cv2.SOLVEPNP_ITERATIVE)
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = cv2.Rodrigues(rv)[0], tv.ravel()
            fits.append(Pose.from_matrix(M))
        out["keypoints"] = {"rotation": _rotation_between(*fits).tolist(),
                            "row_gap": float(px[halves[1], 1].mean() - px[halves[0], 1].mean())}
    return out


def line_times(rows: list[dict], kind: str) -> dict:
    """Per axis: least-squares line time (us/row) with its standard error, and Spearman's rho."""
    from scipy.stats import spearmanr

    R = [r for r in rows if kind in r]
    D = np.array([r[kind]["rotation"] for r in R])
    X = np.array([-r[kind]["row_gap"] * np.asarray(r["omega"]) for r in R])
    fit = {"queries": len(R)}
    for a, axis in enumerate(("x (pitch)", "y (yaw)", "z (roll)")):
        d, x = D[:, a], X[:, a]
        b = float((d * x).sum() / (x * x).sum())
        se = float(np.sqrt(((d - b * x) ** 2).sum() / (len(d) - 1) / (x * x).sum()))
        fit[axis] = {"us_per_row": 1e6 * b, "se_us_per_row": 1e6 * se,
                     "spearman": float(spearmanr(d, x)[0])}
    return fit


def main() -> None:
    import sys

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("map", type=Path, help="a map folder, or a prepared one")
    p.add_argument("--tum", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/tum-fr1-rpy")
    p.add_argument("--out", type=Path, help="write every query's halves here (JSON)")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import calibrate_dump
    from tum_time_offset import _Truth, _stamp

    loc, prepared = calibrate_dump.engine_and_map(args.map)
    queries = calibrate_dump.read_queries(str(args.tum), "tum", set(prepared.names), None)
    truth = _Truth(args.tum / "groundtruth.txt")
    rows = []
    for q in queries.queries:
        r = split_query(loc, prepared, q)
        if r is None:
            continue
        ts = min(max(_stamp(q.name), truth.stamps[0] + 0.01), truth.stamps[-1] - 0.01)
        r["omega"] = ((truth.rotation(ts - 0.01).inv() * truth.rotation(ts + 0.01)).as_rotvec() / 0.02).tolist()
        rows.append(r)
    if args.out:
        args.out.write_text(json.dumps(rows))
    fits = {kind: line_times(rows, kind) for kind in ("dense", "keypoints")}
    lines = ["| halves from | queries | axis | line time (us/row) | +- | Spearman |", "|---|---:|---|---:|---:|---:|"]
    for kind, fit in fits.items():
        for axis in ("x (pitch)", "y (yaw)", "z (roll)"):
            f = fit[axis]
            lines.append(f"| {kind} | {fit['queries']} | {axis} | {f['us_per_row']:.1f} | "
                         f"{f['se_us_per_row']:.1f} | {f['spearman']:.2f} |")
    print("\n".join(lines))  # noqa: T201 (a bench prints its table)
    print(json.dumps(fits))  # noqa: T201


if __name__ == "__main__":
    main()
