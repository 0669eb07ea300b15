"""Engine smoke benchmark: prepare a map, localize a robot run, print errors and latency.

    python bench/engine_smoke.py MAP_FOLDER QUERIES [--prepared DIR] [--max N]
        [--option key=value ...] [--query-option key=value ...]

QUERIES is a robot run (``DIR/robot`` of a synthetic world: poses.txt + camera.json) or a
7-Scenes folder (queries = frames not in the map's database, colour camera 525/525/320/240).

Prints median translation / rotation errors, recall at the standard thresholds, the
localized fraction and per-stage latency percentiles (p50 / p90, milliseconds): wall clock
and process CPU time (all threads); on a shared machine the CPU time is the better estimate
of the latency with the cores to oneself (with num_threads=1 the two coincide when idle).
"""
from __future__ import annotations

import argparse
import ast
import logging
import time
from pathlib import Path

import numpy as np


def _value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("map")
    ap.add_argument("robot", metavar="queries")
    ap.add_argument("--prepared", help="cache folder for the PreparedMap (reused if present)")
    ap.add_argument("--max", type=int, default=None, help="at most this many queries (spread)")
    ap.add_argument("--option", action="append", default=[], help="EngineConfig key=value")
    ap.add_argument("--query-option", action="append", default=[],
                    help="per-query option key=value (localize(options=...))")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING)

    from cloudvision_vps.evaluation.queries import read_7scenes_queries, read_robot_run
    from cloudvision_vps.geometry import pose_errors, recall_table
    from cloudvision_vps.mapstore.format import read_map
    from cloudvision_vps.server.engine import EngineConfig, Localizer, PreparedMap

    cfg = EngineConfig.from_dict(dict(kv.split("=", 1) for kv in args.option) and
                                 {k: _value(v) for k, v in (kv.split("=", 1) for kv in args.option)})
    qopts = {k: _value(v) for k, v in (kv.split("=", 1) for kv in args.query_option)}
    loc = Localizer.from_config(cfg)
    t0 = time.perf_counter()
    if args.prepared and Path(args.prepared).is_dir():
        prepared = PreparedMap.load(args.prepared)
        how = "loaded"
    else:
        prepared = loc.prepare_map(read_map(args.map))
        how = "prepared"
        if args.prepared:
            prepared.save(args.prepared)
    print(f"map {how} in {time.perf_counter() - t0:.1f} s: {prepared.num_images} images, "
          f"{len(prepared.points)} points")
    if (Path(args.robot) / "poses.txt").is_file() or (Path(args.robot) / "robot").is_dir():
        queries = read_robot_run(args.robot).head(args.max)
    else:
        queries = read_7scenes_queries(args.robot, exclude_names=set(prepared.names)).head(args.max)
    et, er, timings, n_loc = [], [], [], 0
    for q in queries.queries:
        img = q.load_rgb()
        res = loc.localize(prepared, img, q.camera, options=qopts or None)
        dt, dr = pose_errors(res.T_map_cam, q.T_map_cam)
        et.append(dt)
        er.append(dr)
        n_loc += res.localized
        timings.append((res.timings_ms, res.details.get("cpu_ms", {})))
        if args.verbose or (res.localized and (dt > 0.05 or dr > 2)):
            print(f"  {q.name}: {res.status} {dt * 100:.2f} cm {dr:.3f} deg conf {res.confidence:.2f}"
                  f" {res.details.get('hypotheses')} {res.message}")
    table = recall_table(et, er)
    print(f"queries {table['n']}, localized {n_loc / max(table['n'], 1):.1%}")
    print(f"median {table['median_t_m'] * 100:.2f} cm, {table['median_r_deg']:.3f} deg")
    print("recall " + "  ".join(f"{k} {v:.1%}" for k, v in table["recall"].items()))
    stages = list(timings[0][0]) if timings else []
    print("  stage      wall p50 / p90 ms     cpu p50 / p90 ms")
    for s in stages:
        w = np.array([t[0].get(s, 0.0) for t in timings])
        c = np.array([t[1].get(s, 0.0) for t in timings])
        print(f"  {s:9s} {np.percentile(w, 50):8.1f} {np.percentile(w, 90):8.1f}"
              f"      {np.percentile(c, 50):8.1f} {np.percentile(c, 90):8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
