"""Record every alignment the engine tries per query, then replay verdict rules over them.

    python bench/verdict_replay.py record --tum ../shared/data/tum-fr1-rpy --out /tmp/v/tum.json
    python bench/verdict_replay.py record --7scenes ../shared/data/7scenes-redkitchen-50 --out /tmp/v/7s.json
    python bench/verdict_replay.py record --world /tmp/world-office --out /tmp/v/office.json
    python bench/verdict_replay.py replay /tmp/v/tum.json /tmp/v/7s.json /tmp/v/office.json
    python bench/verdict_replay.py compare BEFORE.json AFTER.json [--json]
    python bench/verdict_replay.py reliability REC.json ... [--json]

``record`` runs the engine in process (maps built as ``cloudvision eval`` builds them, under
``--maps-dir``) and stores, per query and per attempt, the start's and the aligned pose's error
against the ground truth, the dense support and the keypoint inliers, in the order the engine
aligned them. ``replay`` applies rules of choice (which attempt is reported), acceptance and
early stop to the same attempts and prints, per rule and set, how many queries are localized,
within (5 cm, 2 deg) and wrong (> 25 cm or > 5 deg), and the mean number of attempts: the
decision of bench/README.md ("Verdict") without re-running the engine for each rule.
A replay ignores the confidence gate and the polish of the rule's winner (the recorded polish
is that of the engine that recorded), so confirm a choice with ``cloudvision eval``.
``record --prepared DIR`` keeps the prepared map there (reused when present: records of two
commits on the same map). ``compare`` pairs two records of one set (two commits, each run from
its own checkout; what decided the rival scan, server/engine/README.md "Aliases"): localized,
within (5 cm, 2 deg), wrong, medians, CPU p50 / p90, attempts per query, the queries right in
only one, the median per-query CPU ratio. ``reliability``: the predicted confidence against
the observed fraction within (25 cm, 5 deg) per bin, over the chosen attempt of every query
(localized or not; queries without an attempt are left out).
"""
from __future__ import annotations

import argparse
import json
import logging
import statistics
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("bench.verdict_replay")


class _Recorder:
    """Wraps the engine's verifier: keeps the attempts of the last verdict."""

    def __init__(self, verifier):
        self.verifier, self.last = verifier, None

    def __getattr__(self, name):
        return getattr(self.verifier, name)

    def __call__(self, starts, results, supports, sparse=None):
        self.last = (starts, results, supports, sparse)
        return self.verifier(starts, results, supports, sparse)


def load(args):
    from cloudvision_vps.evaluation.maps import seven_scenes_maps, tum_maps, world_maps

    maps_dir = Path(args.maps_dir)
    if args.tum:
        return tum_maps(args.tum, maps_dir)
    if args.sevenscenes:
        return seven_scenes_maps(args.sevenscenes, maps_dir, kinds=("lidar",))
    return world_maps(args.world, maps_dir, kinds=("lidar",))


def record(args) -> None:
    from cloudvision_vps.geometry import pose_errors
    from cloudvision_vps.server.engine import EngineConfig, Localizer

    maps, queries = load(args)
    engine = Localizer.from_config(EngineConfig.from_dict(dict(kv.split("=", 1) for kv in args.option)))
    prepared = _prepared(engine, maps["lidar"], args.prepared)
    rec = _Recorder(engine.stages.verifier)
    object.__setattr__(engine.stages, "verifier", rec)  # Stages is frozen: a bench-only probe
    rows = []
    for q in queries.head(args.max_queries).queries:
        image = q.load_rgb()
        c0 = time.process_time()
        res = engine.localize(prepared, image, q.camera)
        cpu_s = time.process_time() - c0
        starts, results, supports, sparse = rec.last
        attempts = []
        for s, r, sup, kp in zip(starts, results, supports, sparse or [0] * len(starts)):
            aligned = pose_errors(r.T_cam_map.inverse(), q.T_map_cam) if r.success else None
            attempts.append({"source": s.source, "start": pose_errors(s.T_cam_map.inverse(), q.T_map_cam),
                             "aligned": aligned, "support": float(sup), "keypoint_inliers": int(kp)})
        err = pose_errors(res.T_map_cam, q.T_map_cam) if res.T_map_cam is not None else None
        rows.append({"name": q.name, "status": res.status, "error": err, "confidence": res.confidence,
                     "message": res.message, "best": res.details.get("best"), "cpu_s": cpu_s,
                     "attempts": attempts})
        log.info("%s %s %s", q.name, res.status, err)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rows, indent=1))
    log.info("wrote %s (%d queries)", args.out, len(rows))


def _prepared(engine, map_data, folder):
    from cloudvision_vps.server.engine.prepared import MANIFEST, PreparedMap

    if folder is not None and (Path(folder) / MANIFEST).exists():
        return PreparedMap.load(folder)
    prepared = engine.prepare_map(map_data)
    if folder is not None:
        prepared.save(folder)
    return prepared


# --------------------------------------------------------------------------- replay
MIN_SUPPORT, SPARSE_ACCEPT, SPARSE_FRACTION, SPARSE_MIN_INLIERS = 0.3, 20, 0.3, 8


def _choose(ok, rule: str):
    by_support = max(ok, key=lambda a: (a["support"], a["keypoint_inliers"]))
    by_keypoints = max(ok, key=lambda a: (a["keypoint_inliers"], a["support"]))
    if rule == "support":
        return by_support
    if rule == "keypoints":
        return by_keypoints
    return by_support if by_support["support"] >= MIN_SUPPORT else by_keypoints  # "switch"


def replay_one(rows, choose: str, floor: float, settle: int, min_attempts: int = 2) -> dict:
    loc = good = wrong = 0
    tried = []
    for row in rows:
        seen = []
        for a in row["attempts"]:
            if a["source"] == "polish":
                continue
            seen.append(a)
            ok = [b for b in seen if b["aligned"] is not None]
            if len(seen) >= min_attempts and any(  # the engine's stop rules, + ``settle``
                    b["support"] >= 0.5 or (b["support"] >= MIN_SUPPORT and b["keypoint_inliers"] >= 40)
                    or (settle and b["support"] >= floor and b["keypoint_inliers"] >= settle) for b in ok):
                break
        tried.append(len(seen))
        ok = [b for b in seen if b["aligned"] is not None]
        if not ok:
            continue
        most = max(b["keypoint_inliers"] for b in ok)
        if most >= SPARSE_MIN_INLIERS:
            ok = [b for b in ok if b["keypoint_inliers"] >= SPARSE_FRACTION * most]
        best = _choose(ok, choose)
        if not (best["support"] >= MIN_SUPPORT
                or (best["keypoint_inliers"] >= SPARSE_ACCEPT and best["support"] >= floor)):
            continue
        t, r = best["aligned"]
        loc += 1
        good += t < 0.05 and r < 2.0
        wrong += t > 0.25 or r > 5.0
    return {"localized": loc, "within_5cm_2deg": good, "wrong": wrong,
            "mean_attempts": round(statistics.mean(tried), 2) if tried else 0.0}


def replay(args) -> None:
    sets = {Path(f).stem: json.loads(Path(f).read_text()) for f in args.files}
    rules = [(c, f, s) for c in ("support", "keypoints", "switch") for f in (0.2, 0.05)
             for s in (0, 100)]
    out = {}
    header = "| choose | support floor | settle at | " + " | ".join(
        f"{k} (n={len(v)}) loc / good / wrong / attempts" for k, v in sets.items()) + " |"
    lines = [header, "|" + "---|" * (3 + len(sets))]
    for c, f, s in rules:
        cells = []
        for name, rows in sets.items():
            r = replay_one(rows, c, f, s)
            out.setdefault(f"{c}/{f}/{s}", {})[name] = r
            cells.append(f"{r['localized']} / {r['within_5cm_2deg']} / {r['wrong']} / {r['mean_attempts']}")
        lines.append(f"| {c} | {f} | {s or 'off'} | " + " | ".join(cells) + " |")
    print("\n".join(lines))  # noqa: T201 (a bench prints its table)
    print(json.dumps(out))  # noqa: T201


# --------------------------------------------------------------------------- compare, reliability
RIGHT, WRONG = (0.05, 2.0), (0.25, 5.0)   # (m, deg): recall; a localized pose beyond is wrong
BINS = (0.0, 0.1, 0.3, 0.5, 0.7, 0.87, 0.97, 0.99, 1.0)


def _within(err, bound) -> bool:
    return err is not None and err[0] <= bound[0] and err[1] <= bound[1]


def summary(rows: list[dict]) -> dict:
    loc = [r for r in rows if r["status"] == "localized"]
    right = sum(_within(r["error"], RIGHT) for r in loc)
    wrong = sum(not _within(r["error"], WRONG) for r in loc)
    cpu = [r["cpu_s"] for r in rows]
    return {"queries": len(rows), "localized": len(loc), "right": right,
            "recall": right / max(len(rows), 1), "wrong": wrong, "wrong_rate": wrong / max(len(loc), 1),
            "median_t_cm": 100 * float(np.median([r["error"][0] for r in loc])) if loc else None,
            "median_r_deg": float(np.median([r["error"][1] for r in loc])) if loc else None,
            "cpu_p50_s": float(np.median(cpu)), "cpu_p90_s": float(np.percentile(cpu, 90)),
            "attempts_mean": float(np.mean([len(r["attempts"]) for r in rows]))}


def compare(args) -> None:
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
        print(json.dumps(out, indent=1))  # noqa: T201
        return
    lines = ["| | localized | right (5 cm, 2°) | wrong (25 cm, 5°) | median t (cm) / R (°) | CPU p50 / p90 (s) | attempts |",
             "|---|---|---|---|---|---|---|"]
    for tag in ("before", "after"):
        s = out[tag]
        lines.append(f"| {tag} | {s['localized']}/{s['queries']} | {s['right']} ({100 * s['recall']:.1f} %) | "
                     f"{s['wrong']} ({100 * s['wrong_rate']:.2f} %) | {s['median_t_cm']:.2f} / {s['median_r_deg']:.3f} | "
                     f"{s['cpu_p50_s']:.3f} / {s['cpu_p90_s']:.3f} | {s['attempts_mean']:.2f} |")
    lines += ["", f"right only before: {out['only_before']}", f"right only after: {out['only_after']}",
              f"CPU per query, median ratio after / before: {out['cpu_ratio_p50']:.2f}"]
    print("\n".join(lines))  # noqa: T201


def reliability_table(rows: list[dict]) -> list[dict]:
    p, y = [], []
    for r in rows:
        if r.get("best") is None or not r["attempts"]:
            continue
        p.append(r["confidence"])
        y.append(_within(r["attempts"][r["best"]]["aligned"], WRONG))
    p, y = np.asarray(p), np.asarray(y, bool)
    out = []
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        m = (p >= lo) & ((p < hi) | (hi == 1.0))
        if m.any():
            out.append({"bin": [lo, hi], "n": int(m.sum()), "mean_p": float(p[m].mean()),
                        "observed": float(y[m].mean())})
    return out


def reliability(args) -> None:
    table = reliability_table([r for f in args.files for r in json.loads(Path(f).read_text())])
    if args.json:
        print(json.dumps(table, indent=1))  # noqa: T201
        return
    lines = ["| predicted | n | mean predicted | observed within (25 cm, 5°) |", "|---|---|---|---|"]
    lines += [f"| {t['bin'][0]:.2f}-{t['bin'][1]:.2f} | {t['n']} | {t['mean_p']:.3f} | {t['observed']:.3f} |"
              for t in table]
    print("\n".join(lines))  # noqa: T201


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--tum", type=Path)
    src.add_argument("--7scenes", dest="sevenscenes", type=Path)
    src.add_argument("--world", type=Path)
    r.add_argument("--out", required=True)
    r.add_argument("--maps-dir", default="/tmp/verdict-replay-maps")
    r.add_argument("--max-queries", type=int, default=None)
    r.add_argument("--prepared", help="folder for the prepared map (reused when present)")
    r.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="engine option (string values)")
    p_re = sub.add_parser("replay")
    p_re.add_argument("files", nargs="+")
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--json", action="store_true")
    rel = sub.add_parser("reliability")
    rel.add_argument("files", nargs="+")
    rel.add_argument("--json", action="store_true")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    {"record": record, "replay": replay, "compare": compare, "reliability": reliability}[args.cmd](args)


if __name__ == "__main__":
    main()
