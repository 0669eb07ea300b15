"""Per-query verdict terms and errors for calibrating the covariance and the confidence.

    python bench/calibrate_dump.py --set NAME --map MAP --queries Q --out OUT.pkl
        [--format robot|7scenes|tum] [--prepared DIR] [--max N] [--negatives]

Runs the engine in process (as ``bench/engine_smoke.py``) and records, per query, what the
verifier saw for its chosen hypothesis (support, keypoint inliers, agreement, the runner-up,
the finest level's Hessian, residual variance, per-point score terms and projections) and the
error of that hypothesis against the ground truth, whether it was accepted or not (and the
map's pose noise, ``map_pose_noise``, which the engine adds to the reported covariance):
``dt = t_est - t_true`` (map frame, m), ``dr = log(R_est R_true^T)`` (map frame, rad).
``--negatives``: the queries come from another place (no pose in this map is right).
``--format tum`` also records the ground truth's motion at the query and at its reference
images (``gt_twist``, ``ref_twists``: camera-centre velocity and angular velocity, map frame,
from ``groundtruth.txt``), for the motion model of the ground truth's error in
``bench/calibrate_fit.py``.
Output: a pickle (list of dicts) for ``bench/calibrate_fit.py``. Generated data: /tmp only.
"""
from __future__ import annotations

import argparse
import logging
import pickle
import time
from pathlib import Path

import numpy as np

TUM_CAMERA = ("FULL_OPENCV", 640, 480, [517.306408, 516.469215, 318.643040, 255.313989, 0.262383,
                                        -0.953104, -0.005358, 0.002628, 1.163314, 0, 0, 0])


def read_queries(path: str, fmt: str, exclude: set[str], limit: int | None,
                 poses: str | None = None):
    from cloudvision_vps.evaluation.queries import (read_7scenes_queries, read_pose_file_queries,
                                                    read_robot_run)
    from cloudvision_vps.geometry import Camera

    if fmt == "tum":
        cam = Camera.from_colmap(TUM_CAMERA[0], TUM_CAMERA[1], TUM_CAMERA[2], TUM_CAMERA[3])
        qs = read_pose_file_queries(path, poses or Path(path) / "queries_gt.txt", cam)
    elif fmt == "7scenes":
        qs = read_7scenes_queries(path, exclude_names=exclude)
    else:
        qs = read_robot_run(path)
    return qs.head(limit)


def engine_and_map(path: Path):
    """(a one-thread ``Localizer``, the map at ``path`` prepared for it): a folder this engine
    prepared (``PreparedMap.save``) is loaded, a map folder is prepared here."""
    from cloudvision_vps.mapstore.format import read_map
    from cloudvision_vps.server.engine import Localizer, PreparedMap

    loc = Localizer.from_config({"num_threads": 1})
    path = Path(path)
    prepared = (PreparedMap.load(path) if (path / "prepared.json").is_file()
                else loc.prepare_map(read_map(path)))
    return loc, prepared


def tum_twists(folder: str):
    """-> twist(timestamp): (6,) (camera-centre velocity m/s, angular velocity rad/s, both in
    the map frame, left: ``R(t + h) ~ exp(h w) R(t)``) of the TUM ground truth at the pose
    nearest to that time stamp, central difference over its two neighbours (the file is
    interpolated at the colour time stamps, ~33 ms apart)."""
    from cloudvision_vps.geometry import so3_log
    from scipy.spatial.transform import Rotation

    gt = np.loadtxt(Path(folder) / "groundtruth.txt", comments="#")
    ts, c, R = gt[:, 0], gt[:, 1:4], Rotation.from_quat(gt[:, 4:8]).as_matrix()

    def twist(t: float) -> np.ndarray:
        j = int(np.argmin(np.abs(ts - t)))
        a, b = max(j - 1, 0), min(j + 1, len(ts) - 1)
        h = ts[b] - ts[a]
        return np.concatenate([(c[b] - c[a]) / h, so3_log(R[b] @ R[a].T) / h])

    return twist


def stamp(name: str) -> float:
    """TUM image name (``1305031241.061990.jpg``, ``rgb/...png`` or a bare time stamp) -> s."""
    base = Path(name).name
    for ext in (".jpg", ".png", ".jpeg"):
        base = base[: -len(ext)] if base.lower().endswith(ext) else base
    return float(base)


def keypoint_terms(q, T_cam_map) -> dict:
    """Reprojection residuals (n, 2) px and d uv / d delta (n, 2, 6) (left perturbation of
    ``T_cam_map``) of the keypoint inliers at the chosen pose (empty without keypoints)."""
    from cloudvision_vps.geometry import skew

    if q is None or q.qm is None:
        return {}
    xyz, uv, _ = q.qm.consistent(q.camera, T_cam_map, q.st.initializer.threshold_px)
    if len(xyz) == 0:
        return {"kp_res": np.zeros((0, 2)), "kp_J": np.zeros((0, 2, 6))}
    p = T_cam_map.transform(xyz)
    proj, _, J_uv = q.camera.project_with_jacobian(p)
    return {"kp_res": proj - uv, "kp_J": np.concatenate([J_uv, -J_uv @ skew(p)], axis=2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--set", required=True, help="name of the query set (recorded)")
    ap.add_argument("--map", required=True)
    ap.add_argument("--queries", required=True)
    ap.add_argument("--format", choices=("robot", "7scenes", "tum"), default="robot")
    ap.add_argument("--prepared", help="PreparedMap cache folder (reused if present)")
    ap.add_argument("--max", type=int, default=None)
    ap.add_argument("--poses", help="tum: the query list (default QUERIES/queries_gt.txt), e.g. "
                                    "held-out frames of the map's own recording")
    ap.add_argument("--negatives", action="store_true", help="queries from another place")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    from cloudvision_vps.geometry import so3_log
    from cloudvision_vps.mapstore.format import read_map
    from cloudvision_vps.server.engine import Localizer, PreparedMap
    from cloudvision_vps.server.engine import verify

    loc = Localizer.from_config({})
    prepared = None
    if args.prepared and Path(args.prepared).is_dir():
        prepared = PreparedMap.load(args.prepared)
        try:
            loc.check_compatible(prepared)
        except ValueError as exc:  # prepared with other models: prepared again
            logging.warning("%s: %s", args.prepared, exc)
            prepared = None
    if prepared is None:
        prepared = loc.prepare_map(read_map(args.map))
        if args.prepared:
            prepared.save(args.prepared, overwrite=True)
    seen: dict = {}
    original = verify.Verifier.__call__

    def spy(self, hypotheses, results, supports, sparse=None):
        verdict = original(self, hypotheses, results, supports, sparse)
        seen.update(hypotheses=hypotheses, results=results, supports=supports, sparse=sparse,
                    verdict=verdict)
        return verdict

    verify.Verifier.__call__ = spy
    from cloudvision_vps.server.engine import pipeline

    original_kp = pipeline.Localizer._keypoint_inliers

    def spy_kp(self, q, res):  # the query's keypoint matches, for the chosen pose's residuals
        seen["query"] = q
        return original_kp(self, q, res)

    pipeline.Localizer._keypoint_inliers = spy_kp
    queries = read_queries(args.queries, args.format, set(prepared.names), args.max, args.poses)
    twist = tum_twists(args.queries) if args.format == "tum" and not args.negatives else None
    rows = []
    t0 = time.perf_counter()
    for q in queries.queries:
        seen.clear()
        res = loc.localize(prepared, q.load_rgb(), q.camera)
        v = seen["verdict"]
        row = {"set": args.set, "name": q.name, "negative": bool(args.negatives),
               "localized": bool(res.localized), "confidence": float(res.confidence),
               "message": res.message, "covariance": res.covariance,
               "T_map_cam": None if res.T_map_cam is None else res.T_map_cam.matrix(),
               "references": list(res.references),
               "map_pose_noise": prepared.info.get("pose_noise")}
        if twist is not None:
            row.update(gt_twist=twist(stamp(q.name)),
                       ref_twists=[twist(stamp(n)) for n in res.references])
        if v.best is not None:
            r = seen["results"][v.best]
            T_est = r.T_cam_map.inverse()
            row.update(best=v.best, support=float(seen["supports"][v.best]),
                       sparse=int(seen["sparse"][v.best]) if seen["sparse"] else 0,
                       supports=list(map(float, seen["supports"])),
                       sparses=list(map(int, seen["sparse"] or [])),
                       poses=[x.T_cam_map.inverse().matrix() for x in seen["results"]],
                       success=[x.success for x in seen["results"]],
                       source=seen["hypotheses"][v.best].source,
                       T_best=T_est.matrix(), H=r.H, sigma2=float(r.sigma2), cost=float(r.cost),
                       num_points=int(r.num_points), scores=r.scores, score_uv=r.score_uv,
                       score_J=None if r.score_J is None else r.score_J.astype(np.float32))
            row.update(keypoint_terms(seen.get("query"), r.T_cam_map))
            if q.T_map_cam is not None and not args.negatives:
                T_true = q.T_map_cam
                row.update(T_true=T_true.matrix(), dt=T_est.t - T_true.t,
                           dr=so3_log(T_est.R @ T_true.R.T))
        rows.append(row)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "wb") as f:
        pickle.dump(rows, f)
    n_loc = sum(r["localized"] for r in rows)
    print(f"{args.set}: {len(rows)} queries, {n_loc} localized, "
          f"{time.perf_counter() - t0:.0f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
