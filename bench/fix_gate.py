"""The SDK's odometry gate (``cloudvision_vps.client.trust.FixGate``) replayed on engine fixes.

    python bench/fix_gate.py record --map MAP --queries Q [--format robot|7scenes|tum]
        [--prepared DIR] [--option min_confidence=0] --out FIXES.pkl
    python bench/fix_gate.py replay FIXES.pkl ... [--seeds 10] [--json OUT.json]

``record`` runs the engine in process on a query sequence (in its order: a robot's run, the
tum-fr1-rpy queries in time) and keeps each answer (status, ``T_map_cam``, covariance,
confidence) and the ground truth. ``replay`` gives each sequence an odometry: the ground
truth's step-to-step motion times ``exp(noise)``, the noise drawn per step from a drift model
("2%": 5 mm + 2 % of the distance, 0.2 deg + 1 deg/m + 2 % of the turn; "5%": 1 cm + 5 %,
0.5 deg + 2 deg/m + 5 %; "10%": 2 cm + 10 %, 1 deg + 4 deg/m + 10 %: worse than the gate
assumes), ``--seeds`` odometries per model; the gate runs with its defaults
(``OdometryNoise()``: 2 cm + 5 %, 1 deg + 2 deg/m + 5 %). Per set and model: localized fixes, those
within (5 cm, 2 deg) and wrong (> 25 cm or > 5 deg), and of them the ones the gate passed
(mean and range over the seeds): "right passed" / "wrong passed" grade the pose the gate
accepted (``GateDecision.T_map_cam``: the other place of an ambiguous answer when the
odometry agrees with it). Generated data: /tmp only.
"""
from __future__ import annotations

import argparse
import json
import logging
import pickle
import sys
from pathlib import Path

import numpy as np

DRIFTS = {
    "2%": dict(t_floor=0.005, t_per_m=0.02, r_floor=0.2, r_per_m=1.0, r_per_deg=0.02),
    "5%": dict(t_floor=0.01, t_per_m=0.05, r_floor=0.5, r_per_m=2.0, r_per_deg=0.05),
    "10%": dict(t_floor=0.02, t_per_m=0.10, r_floor=1.0, r_per_m=4.0, r_per_deg=0.10),
}


def record(args) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from calibrate_dump import read_queries

    from cloudvision_vps.mapstore.format import read_map
    from cloudvision_vps.server.engine import EngineConfig, Localizer, PreparedMap

    options = {k: json.loads(v) for k, v in (o.split("=", 1) for o in args.option)}
    loc = Localizer.from_config(EngineConfig.from_dict(options))
    if args.prepared and Path(args.prepared, "prepared.json").is_file():
        prepared = PreparedMap.load(args.prepared)
    else:
        prepared = loc.prepare_map(read_map(args.map))
        if args.prepared:
            prepared.save(args.prepared)
    queries = read_queries(args.queries, args.format, set(prepared.names), None)
    rows = []
    for q in queries.queries:
        r = loc.localize(prepared, q.load_rgb(), q.camera)
        rows.append({"name": q.name, "status": r.status, "confidence": r.confidence,
                     "T": None if r.T_map_cam is None else r.T_map_cam.matrix(),
                     "cov": None if r.covariance is None else np.asarray(r.covariance),
                     "T_alt": None if r.T_map_cam_alternative is None
                     else r.T_map_cam_alternative.matrix(),
                     "T_true": q.T_map_cam.matrix()})
    with open(args.out, "wb") as f:
        pickle.dump({"set": Path(args.queries).name, "options": options, "rows": rows}, f)
    logging.info("%s: %d queries, %d localized", args.out, len(rows),
                 sum(r["status"] == "localized" for r in rows))
    return 0


def odometry(T_true: list, drift: dict, rng) -> list:
    """Odometry poses (odom <- cam) along the true poses, noise drawn per step."""
    from cloudvision_vps.geometry import Pose

    out = [T_true[0]]
    for a, b in zip(T_true[:-1], T_true[1:]):
        D = a.inverse() @ b
        dist, turned = np.linalg.norm(D.t), np.degrees(np.linalg.norm(D.log()[3:]))
        s_t = drift["t_floor"] + drift["t_per_m"] * dist
        s_r = np.radians(drift["r_floor"] + drift["r_per_m"] * dist + drift["r_per_deg"] * turned)
        eps = np.concatenate([rng.normal(0, s_t, 3), rng.normal(0, s_r, 3)])
        out.append(out[-1] @ D @ Pose.exp(eps))
    return out


def replay_one(rows: list, drift: dict, seed: int) -> dict:
    from cloudvision_vps.client.trust import FixGate
    from cloudvision_vps.geometry import Pose

    T_true = [Pose.from_matrix(r["T_true"], check=False) for r in rows]
    odo = odometry(T_true, drift, np.random.default_rng(seed))
    gate = FixGate()
    n = dict.fromkeys(("localized", "right", "wrong", "passed", "right_passed", "wrong_passed"), 0)
    for r, Tt, To in zip(rows, T_true, odo):
        if r["status"] != "localized":
            continue
        T = Pose.from_matrix(r["T"], check=False)
        right, wrong = _grade(T, Tt)
        alt = r.get("T_alt")  # the other place of an ambiguous verdict (records since 2026-12-18)
        fix = _Fix(T, r["cov"], None if alt is None else Pose.from_matrix(alt, check=False))
        d = gate.check(fix, To)
        ok_right, ok_wrong = _grade(d.T_map_cam, Tt) if d.accepted else (False, False)
        for k, v in (("localized", 1), ("right", right), ("wrong", wrong), ("passed", d.accepted),
                     ("right_passed", ok_right), ("wrong_passed", ok_wrong)):
            n[k] += int(v)
    return n


def _grade(T, T_true) -> tuple[bool, bool]:
    """(right: within 5 cm and 2 deg, wrong: off by more than 25 cm or 5 deg)."""
    dt, dr = T.distance(T_true)
    return dt < 0.05 and dr < 2.0, dt > 0.25 or dr > 5.0


class _Fix:
    """A recorded answer as ``FixGate.check`` reads it (the accepted pose is the decision's)."""

    localized = True

    def __init__(self, T_map_cam, covariance, T_map_cam_alternative):
        self.T_map_cam, self.T_map_cam_alternative = T_map_cam, T_map_cam_alternative
        self.covariance = covariance if covariance is not None else np.zeros((6, 6))


def replay(args) -> int:
    out, lines = [], ["| set | engine options | odometry | queries | localized | right (5 cm, 2°) | "
                      "wrong | passed | right passed | wrong passed |", "|---|---|---|---|---|---|---|---|---|---|"]
    for path in args.records:
        with open(path, "rb") as f:
            rec = pickle.load(f)
        for name, drift in DRIFTS.items():
            runs = [replay_one(rec["rows"], drift, s) for s in range(args.seeds)]
            agg = {k: {"mean": float(np.mean([r[k] for r in runs])), "min": min(r[k] for r in runs),
                       "max": max(r[k] for r in runs)} for k in runs[0]}
            out.append({"record": str(path), "set": rec["set"], "options": rec["options"],
                        "odometry": name, "queries": len(rec["rows"]), "seeds": args.seeds, **agg})

            def cell(k):
                a = agg[k]
                return f"{a['mean']:.1f}" + ("" if a["min"] == a["max"] else f" ({a['min']}-{a['max']})")

            lines.append(f"| {rec['set']} | {json.dumps(rec['options']) if rec['options'] else '-'} | "
                         f"{name} | {len(rec['rows'])} | {runs[0]['localized']} | {runs[0]['right']} | "
                         f"{runs[0]['wrong']} | {cell('passed')} | {cell('right_passed')} | {cell('wrong_passed')} |")
    print("\n".join(lines))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--map", required=True)
    r.add_argument("--queries", required=True)
    r.add_argument("--format", choices=("robot", "7scenes", "tum"), default="robot")
    r.add_argument("--prepared", help="PreparedMap folder (reused when present)")
    r.add_argument("--option", action="append", default=[], help="engine option KEY=JSON")
    r.add_argument("--out", required=True)
    p = sub.add_parser("replay")
    p.add_argument("records", nargs="+")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--json")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("faiss").setLevel(logging.WARNING)  # its loader's messages
    return record(args) if args.cmd == "record" else replay(args)


if __name__ == "__main__":
    raise SystemExit(main())
