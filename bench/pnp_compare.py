"""PoseLib vs OpenCV PnP on the same real 2D-3D problems: accuracy and time per call.

    python bench/pnp_compare.py --tum ../shared/data/tum-fr1-rpy --map /tmp/x/maps/tum-.../lidar
    python bench/pnp_compare.py --7scenes ../shared/data/7scenes-redkitchen-50 --map /tmp/x/maps/depth-all/lidar

The problems are the engine's own: its keypoints (``EngineConfig`` defaults) of every database
image lifted through the map, each query's keypoints matched (ratio test) to each of its
``--refs`` nearest database images by ground truth (choosing the references by ground truth
isolates the solver from retrieval; both solvers get identical matches). Each problem is
solved with the engine's options (1000 iterations, 99.9 %, 4 px) by every method, the methods
interleaved per problem, ``--repeat`` times each (the fastest kept); pose errors against the
query's ground truth. Times are ratios within this run only (the machine is shared).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def _problems(map_dir: Path, queries, refs: int):
    from cloudvision_vps.evaluation.baselines.base import decode_image
    from cloudvision_vps.mapstore.format import read_map
    from cloudvision_vps.server.engine import EngineConfig
    from cloudvision_vps.server.engine.factory import keypoint_initializer

    m = read_map(map_dir)
    init = keypoint_initializer(EngineConfig())
    pts = np.asarray(m.points, np.float64)
    kps = [init.prepare(decode_image(im.data), im.camera, im.T_map_cam, pts[m.covisible(i)])
           for i, im in enumerate(m.images)]
    centres = np.array([im.T_map_cam.t for im in m.images])
    out = []
    for q in queries.queries:
        uv, desc = init.detect(q.load_rgb())
        near = np.argsort(np.linalg.norm(centres - q.T_map_cam.t, axis=1))[:refs]
        for i in near:
            mt = init.match(desc, np.asarray(kps[i].descriptors))
            if len(mt) >= 6:
                out.append((q, np.asarray(kps[i].xyz, np.float64)[mt[:, 1]], uv[mt[:, 0]]))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--tum", type=Path)
    src.add_argument("--7scenes", dest="sevenscenes", type=Path)
    p.add_argument("--map", type=Path, required=True, help="the map the eval built for this set")
    p.add_argument("--camera", default=None, help="TUM colour camera (default: the published one)")
    p.add_argument("--refs", type=int, default=3)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--methods", default="poselib,magsac")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)

    from cloudvision_vps.evaluation.maps import TUM_FR1_CAMERA
    from cloudvision_vps.evaluation.queries import read_7scenes_queries, read_pose_file_queries
    from cloudvision_vps.mapstore.readers.common import parse_camera_spec
    from cloudvision_vps.server.engine.pnp import PnPOptions, solve_pnp

    if a.tum:
        cam = parse_camera_spec(a.camera or TUM_FR1_CAMERA, 640, 480, "camera")
        queries = read_pose_file_queries(a.tum, a.tum / "queries_gt.txt", cam, "tum")
    else:
        queries = read_7scenes_queries(a.sevenscenes)
    t0 = time.perf_counter()
    probs = _problems(a.map, queries, a.refs)
    methods = a.methods.split(",")
    opts = {m: PnPOptions(method=m, threshold_px=4.0, min_inliers=12, max_iterations=1000,
                          confidence=0.999, refine=False) for m in methods}
    rec = {m: [] for m in methods}
    for q, xyz, uv in probs:
        for m in methods:
            best, sol = np.inf, None
            for _ in range(a.repeat):
                c0 = time.perf_counter()
                sol, _ = solve_pnp(xyz, uv, q.camera, opts[m])
                best = min(best, time.perf_counter() - c0)
            if sol is None:
                rec[m].append({"query": q.name, "matches": len(xyz), "ok": False, "ms": 1e3 * best})
            else:
                dt, dr = sol.T_cam_map.inverse().distance(q.T_map_cam)
                rec[m].append({"query": q.name, "matches": len(xyz), "ok": True, "ms": 1e3 * best,
                               "inliers": sol.num_inliers, "t_cm": 100 * dt, "r_deg": dr})
    summary = {}
    for m in methods:
        r = rec[m]
        ok = [x for x in r if x["ok"]]
        t = np.array([x["t_cm"] for x in ok])
        rr = np.array([x["r_deg"] for x in ok])
        summary[m] = {
            "problems": len(r), "solved": len(ok),
            "median_t_cm": float(np.median(t)) if ok else None,
            "median_r_deg": float(np.median(rr)) if ok else None,
            "within_5cm_2deg": int(np.sum((t <= 5) & (rr <= 2))),
            "within_25cm_5deg": int(np.sum((t <= 25) & (rr <= 5))),
            "median_ms": float(np.median([x["ms"] for x in r])),
            "total_ms": float(np.sum([x["ms"] for x in r])),
        }
    base = methods[-1]
    for m in methods:
        summary[m]["time_ratio_vs_" + base] = summary[m]["total_ms"] / summary[base]["total_ms"]
    # paired: problems both solved, which pose is closer to the ground truth
    both = [(x, y) for x, y in zip(rec[methods[0]], rec[base]) if x["ok"] and y["ok"]]
    paired = {"both_solved": len(both),
              f"{methods[0]}_closer_t": sum(x["t_cm"] < y["t_cm"] for x, y in both),
              "median_delta_t_cm": float(np.median([x["t_cm"] - y["t_cm"] for x, y in both])) if both else None}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    res = {"source": str(a.tum or a.sevenscenes), "map": str(a.map), "refs": a.refs, "repeat": a.repeat,
           "loadavg": open("/proc/loadavg").read().split()[:3], "wall_s": time.perf_counter() - t0,
           "summary": summary, "paired": paired, "problems": rec}
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({"summary": summary, "paired": paired, "loadavg": res["loadavg"]}, indent=1))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
