"""Where does the engine's own cost put a tum-fr1-rpy query when it starts at the truth? For
each query the dense LM is started at the ground-truth pose, on the points of the 2 database
images nearest to it (as the engine selects them for a start there), and run as the engine runs
it from a PnP start (the 2 finest levels), from a rough start (every level) and on the finest
level alone; no keypoints (no PnP ran). If the images and the ground truth agreed, the LM would
stay near the truth; how far it moves, and whether the move follows the turn rate, says how much
of the score any start or verdict could recover. A diagnostic fitted on the ground truth, never a
score.

    python bench/tum_from_truth.py MAP [--tum ../shared/data/tum-fr1-rpy] [--out results.json]
    python bench/tum_time_offset.py results.json --rate-fit --offsets-ms 0   # the move vs the rate
    python bench/tum_from_truth.py PREPARED --queries DIR --format 7scenes|robot   # another set
    python bench/tum_from_truth.py MAP --poses FRAMES.txt   # e.g. map frames, no query at all

MAP: the tum-fr1-rpy map (``cloudvision eval --tum ... --out OUT`` leaves it in
``OUT/maps/tum-full_opencv-*/lidar``), prepared here, or a folder this engine prepared
(``PreparedMap.save``); ``--queries DIR --format 7scenes|robot`` runs another set on its map (a
7-Scenes folder, a synthetic world's ``robot/``: exact poses, where the LM should stay put).
One engine thread; ~0.5 s per query. Prints a table and the JSON;
``--out`` writes the poses as ``cloudvision eval``'s results.json (one row per variant), which
``tum_time_offset.py`` re-scores and regresses on the rate.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

#: the LM's levels per variant, as indices into the engine's coarse-to-fine list
VARIANTS = {"2 finest levels (a PnP start's)": slice(-2, None),
            "every level (a rough start's)": slice(None),
            "the finest level": slice(-1, None)}


def from_truth(loc, prepared, q) -> dict:
    """One query: the support at the truth and, per variant, the pose ``T_map_cam`` the LM
    reaches from it and its support (finest level, the engine's inlier threshold)."""
    from cloudvision_vps.server.engine import lm
    from cloudvision_vps.server.engine import pipeline as pl
    from cloudvision_vps.server.engine.verify import support_fraction

    img, st = q.load_rgb(), loc.stages
    refs = loc._references(prepared, img, None, st)[0]
    query = pl._Query(prepared, q.camera, loc.dense(img, q.camera), None, refs, st, pl._Timer.start())
    T0 = q.T_map_cam.inverse()
    sel, levels, _ = loc._select(query, T0)
    threshold = st.verifier.inlier_threshold
    out = {"name": q.name, "support_at_truth": support_fraction(sel.xyz, levels[-1], T0, st.lm_options,
                                                                threshold)}
    for label, part in VARIANTS.items():
        res = lm.align(sel.xyz, levels[part], T0, st.lm_options)
        out[label] = {"T_map_cam": res.T_cam_map.inverse(),
                      "support": support_fraction(sel.xyz, levels[-1], res.T_cam_map, st.lm_options,
                                                  threshold)}
    return out


def as_results(rows: list[dict], truths: dict) -> dict:
    """The poses as ``cloudvision eval``'s results.json (its own ``QueryRecord``), a row per
    variant. ``truths``: name -> ground-truth ``T_map_cam``."""
    from cloudvision_vps.evaluation.results import QueryRecord

    return {"rows": [{"key": label, "label": f"from the truth: {label}",
                      "queries": [QueryRecord(r["name"], truths[r["name"]], r[label]["T_map_cam"],
                                              0.0).to_json() for r in rows]}
                     for label in VARIANTS]}


def summary(rows: list[dict], truths: dict) -> list[dict]:
    """Per variant: the median move from the truth (cm, deg), the share within (5 cm, 2 deg)
    of it, and the median support at the truth and where the LM ended. ``truths``: name ->
    ground-truth ``T_map_cam``."""
    from cloudvision_vps.geometry import pose_errors

    out = []
    for label in VARIANTS:
        t, r = np.array([pose_errors(row[label]["T_map_cam"], truths[row["name"]]) for row in rows]).T
        out.append({"variant": label, "queries": len(rows), "median_move_cm": 100 * float(np.median(t)),
                    "median_move_deg": float(np.median(r)),
                    "within_5cm_2deg": float(np.mean((t < 0.05) & (r < 2))),
                    "support_at_truth": float(np.median([x["support_at_truth"] for x in rows])),
                    "support_after": float(np.median([x[label]["support"] for x in rows]))})
    return out


def main() -> None:
    import sys

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("map", type=Path, help="a map folder, or a prepared one")
    p.add_argument("--tum", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/tum-fr1-rpy")
    p.add_argument("--queries", type=Path, help="another query set (default: --tum's protocol)")
    p.add_argument("--format", default="tum", choices=("tum", "7scenes", "robot"))
    p.add_argument("--poses", type=Path, help="tum: the frames to start from (default "
                   "queries_gt.txt), e.g. map frames that are not database images")
    p.add_argument("--out", type=Path, help="write the poses here (results.json of cloudvision eval)")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import calibrate_dump

    loc, prepared = calibrate_dump.engine_and_map(args.map)
    queries = calibrate_dump.read_queries(str(args.queries or args.tum), args.format,
                                          set(prepared.names), None,
                                          str(args.poses) if args.poses else None)
    rows = [from_truth(loc, prepared, q) for q in queries.queries]
    truths = {q.name: q.T_map_cam for q in queries.queries}
    if args.out:
        args.out.write_text(json.dumps(as_results(rows, truths)))
    fits = summary(rows, truths)
    lines = ["| LM from the truth on | queries | median move (cm / deg) | within (5 cm, 2°) % | "
             "support at the truth / after |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {f['variant']} | {f['queries']} | {f['median_move_cm']:.2f} / {f['median_move_deg']:.3f} | "
              f"{100 * f['within_5cm_2deg']:.1f} | {f['support_at_truth']:.3f} / {f['support_after']:.3f} |"
              for f in fits]
    print("\n".join(lines))  # noqa: T201 (a bench prints its table)
    print(json.dumps(fits))  # noqa: T201


if __name__ == "__main__":
    main()
