"""Every alignment of every query, recorded; two records paired; a reliability table.

    python bench/attempts.py record (--tum DIR | --7scenes DIR | --world DIR) --out REC.json
        [--maps-dir DIR] [--prepared DIR] [--max N] [--option KEY=VALUE ...]
    python bench/attempts.py compare BEFORE.json AFTER.json [--json]
    python bench/attempts.py reliability REC.json ... [--json]

``record`` runs the engine in process on a benchmark set (the maps and queries of
``cloudvision eval --tum / --7scenes / --world``; the map prepared once into ``--prepared``)
and writes, per query: status, error (m, deg) against the ground truth, confidence, CPU
seconds, message, the chosen attempt and every attempt (its start, start and aligned error,
dense support, keypoint inliers). This is what decided the rival scan of
``hypotheses.RetrievedPnP`` (server/engine/README.md, "Aliases"): records of two commits
(run each from its own checkout) paired by ``compare``; the margin rules were replayed on the
attempts. ``compare`` prints per set: localized, right within (5 cm, 2 deg), wrong (localized,
off by more than (25 cm, 5 deg)), medians, CPU p50 / p90, attempts per query, the queries right
in only one, the median per-query CPU ratio. ``reliability``: predicted confidence vs the
observed fraction within (25 cm, 5 deg), per bin, over the chosen attempt of every query
(localized or not; a query without any attempt is left out).
"""
from __future__ import annotations

import argparse
import ast
import json
import logging
import time
from pathlib import Path

import numpy as np

RIGHT = (0.05, 2.0)      # recall threshold (m, deg)
WRONG = (0.25, 5.0)      # a localized pose off by more than this is wrong (the confidence's bound)
BINS = (0.0, 0.1, 0.3, 0.5, 0.7, 0.87, 0.97, 0.99, 1.0)


def _value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _error(T_est, T_true) -> list[float]:
    dt, dr = T_est.distance(T_true)
    return [float(dt), float(dr)]


class _Recorder:
    """Wraps the engine's verifier: keeps the arguments of its last call."""

    def __init__(self, verifier):
        self.verifier, self.last = verifier, None

    def __getattr__(self, name):
        return getattr(self.verifier, name)

    def __call__(self, hyps, results, supports, sparse=None):
        self.last = (hyps, results, supports, sparse)
        return self.verifier(hyps, results, supports, sparse)


def _set(args):
    from cloudvision_vps.evaluation.maps import seven_scenes_maps, tum_maps, world_maps

    maps_dir = Path(args.maps_dir or Path(args.out).with_suffix("").as_posix() + "-maps")
    if args.tum:
        return tum_maps(args.tum, maps_dir)
    if args.seven_scenes:
        return seven_scenes_maps(args.seven_scenes, maps_dir, kinds=("lidar",))
    return world_maps(args.world, maps_dir, kinds=("lidar",))


def record(args) -> int:
    from cloudvision_vps.server.engine import EngineConfig, Localizer
    from cloudvision_vps.server.engine.prepared import PreparedMap

    maps, queries = _set(args)
    options = {k: _value(v) for k, v in (kv.split("=", 1) for kv in args.option)}
    engine = Localizer.from_config(EngineConfig.from_dict(options))
    prepared_dir = Path(args.prepared) if args.prepared else None
    if prepared_dir is not None and (prepared_dir / "prepared.json").exists():
        prepared = PreparedMap.load(prepared_dir)
    else:
        prepared = engine.prepare_map(maps["lidar"])
        if prepared_dir is not None:
            prepared.save(prepared_dir)
    rec = _Recorder(engine.stages.verifier)
    object.__setattr__(engine.stages, "verifier", rec)
    qs = queries.head(args.max).queries if args.max else queries.queries
    rows = []
    for q in qs:
        img = q.load_rgb()
        c0 = time.process_time()
        res = engine.localize(prepared, img, q.camera)
        cpu = time.process_time() - c0
        hyps, results, supports, sparse = rec.last or ([], [], [], None)
        attempts = [{"start": h.source, "start_error": _error(h.T_cam_map.inverse(), q.T_map_cam),
                     "error": _error(r.T_cam_map.inverse(), q.T_map_cam) if r.success else None,
                     "support": float(s), "keypoint_inliers": int(k)}
                    for h, r, s, k in zip(hyps, results, supports, sparse or [0] * len(hyps))]
        rows.append({"name": q.name, "status": res.status, "confidence": float(res.confidence),
                     "error": _error(res.T_map_cam, q.T_map_cam) if res.T_map_cam is not None else None,
                     "cpu_s": cpu, "message": res.message, "best": res.details.get("best"),
                     "attempts": attempts})
        rec.last = None
    Path(args.out).write_text(json.dumps(rows, indent=1))
    print(json.dumps(summary(rows)))
    return 0


def _within(e, bound) -> bool:
    return e is not None and e[0] <= bound[0] and e[1] <= bound[1]


def summary(rows: list[dict]) -> dict:
    loc = [r for r in rows if r["status"] == "localized"]
    right = [r for r in loc if _within(r["error"], RIGHT)]
    wrong = [r for r in loc if not _within(r["error"], WRONG)]
    cpu = [r["cpu_s"] for r in rows]
    return {"queries": len(rows), "localized": len(loc), "right": len(right),
            "recall": len(right) / max(len(rows), 1), "wrong": len(wrong),
            "wrong_rate": len(wrong) / max(len(loc), 1),
            "median_t_cm": 100 * float(np.median([r["error"][0] for r in loc])) if loc else None,
            "median_r_deg": float(np.median([r["error"][1] for r in loc])) if loc else None,
            "cpu_p50_s": float(np.median(cpu)), "cpu_p90_s": float(np.percentile(cpu, 90)),
            "attempts_mean": float(np.mean([len(r["attempts"]) for r in rows]))}


def compare(args) -> int:
    a = {r["name"]: r for r in json.loads(Path(args.before).read_text())}
    b = {r["name"]: r for r in json.loads(Path(args.after).read_text())}
    both = [k for k in a if k in b]

    def ok(r):
        return r["status"] == "localized" and _within(r["error"], RIGHT)

    out = {"before": summary(list(a.values())), "after": summary(list(b.values())),
           "only_before": [k for k in both if ok(a[k]) and not ok(b[k])],
           "only_after": [k for k in both if ok(b[k]) and not ok(a[k])],
           "cpu_ratio_p50": float(np.median([b[k]["cpu_s"] / a[k]["cpu_s"] for k in both]))}
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print("| | localized | right (5 cm, 2°) | wrong (25 cm, 5°) | median t (cm) / R (°) | CPU p50 / p90 (s) | attempts |")
    print("|---|---|---|---|---|---|---|")
    for tag in ("before", "after"):
        s = out[tag]
        print(f"| {tag} | {s['localized']}/{s['queries']} | {s['right']} ({100 * s['recall']:.1f} %) | "
              f"{s['wrong']} ({100 * s['wrong_rate']:.2f} %) | {s['median_t_cm']:.2f} / {s['median_r_deg']:.3f} | "
              f"{s['cpu_p50_s']:.3f} / {s['cpu_p90_s']:.3f} | {s['attempts_mean']:.2f} |")
    print(f"\nright only before: {out['only_before']}\nright only after: {out['only_after']}\n"
          f"CPU per query, median ratio after / before: {out['cpu_ratio_p50']:.2f}")
    return 0


def reliability_table(rows: list[dict]) -> list[dict]:
    p, y = [], []
    for r in rows:
        if r["best"] is None or not r["attempts"]:
            continue
        p.append(r["confidence"])
        y.append(_within(r["attempts"][r["best"]]["error"], WRONG))
    p, y = np.asarray(p), np.asarray(y, bool)
    out = []
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        m = (p >= lo) & ((p < hi) | (hi == 1.0))
        if m.any():
            out.append({"bin": [lo, hi], "n": int(m.sum()), "mean_p": float(p[m].mean()),
                        "observed": float(y[m].mean())})
    return out


def reliability(args) -> int:
    rows = [r for f in args.records for r in json.loads(Path(f).read_text())]
    table = reliability_table(rows)
    if args.json:
        print(json.dumps(table, indent=1))
        return 0
    print("| predicted | n | mean predicted | observed within (25 cm, 5°) |\n|---|---|---|---|")
    for t in table:
        print(f"| {t['bin'][0]:.2f}-{t['bin'][1]:.2f} | {t['n']} | {t['mean_p']:.3f} | {t['observed']:.3f} |")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    g = r.add_mutually_exclusive_group(required=True)
    g.add_argument("--tum")
    g.add_argument("--7scenes", dest="seven_scenes")
    g.add_argument("--world")
    r.add_argument("--out", required=True)
    r.add_argument("--maps-dir")
    r.add_argument("--prepared", help="cache folder for the PreparedMap (reused if present)")
    r.add_argument("--max", type=int)
    r.add_argument("--option", action="append", default=[], help="EngineConfig KEY=VALUE")
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--json", action="store_true")
    rel = sub.add_parser("reliability")
    rel.add_argument("records", nargs="+")
    rel.add_argument("--json", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    return {"record": record, "compare": compare, "reliability": reliability}[args.cmd](args)


if __name__ == "__main__":
    raise SystemExit(main())
