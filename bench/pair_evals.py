"""Pair two ``cloudvision eval`` runs of the same queries (two commits, two settings), per query.

    python bench/pair_evals.py BEFORE_DIR AFTER_DIR [--row ours] [--names before,after] [--json]

Each DIR is an eval ``--out`` folder (its ``results.json``). Prints one Markdown row: queries in
both, localized, within (5 cm, 2 deg), wrong (> 25 cm or > 5 deg among the localized), the
queries within (5 cm, 2 deg) in only one of the two, the medians (a query not localized counts
as an infinite error), p50 / p95 latency and their ratios (after / before). How the
bd81f6b-against-today table of the closing notes was made (one folder per set and version).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def queries(folder: str, row: str) -> dict:
    doc = json.loads((Path(folder) / "results.json").read_text())
    rows = [r for r in doc["rows"] if r["key"] == row]
    if not rows:
        raise SystemExit(f"{folder}: no row {row!r} (rows: {[r['key'] for r in doc['rows']]})")
    return {q["name"]: q for q in rows[0]["queries"]}


def right(q: dict) -> bool:
    return q["status"] == "localized" and q["error_t_m"] < 0.05 and q["error_r_deg"] < 2


def wrong(q: dict) -> bool:
    return q["status"] == "localized" and (q["error_t_m"] > 0.25 or q["error_r_deg"] > 5)


def summary(a: dict, b: dict) -> dict:
    names = sorted(set(a) & set(b))

    def med(d, key):
        return float(np.median([d[n][key] if d[n]["status"] == "localized" else np.inf
                                for n in names]))

    out = {"queries": len(names)}
    for tag, d in (("before", a), ("after", b)):
        lat = np.percentile([d[n]["latency_ms"] for n in names], [50, 95])
        out[tag] = {"localized": sum(d[n]["status"] == "localized" for n in names),
                    "right": sum(right(d[n]) for n in names),
                    "wrong": sum(wrong(d[n]) for n in names),
                    "median_t_cm": 100 * med(d, "error_t_m"), "median_r_deg": med(d, "error_r_deg"),
                    "p50_ms": float(lat[0]), "p95_ms": float(lat[1])}
    out["right_only_before"] = sum(right(a[n]) and not right(b[n]) for n in names)
    out["right_only_after"] = sum(right(b[n]) and not right(a[n]) for n in names)
    return out


def markdown(name: str, s: dict) -> str:
    a, b, n = s["before"], s["after"], s["queries"]
    return (f"| {name} | {n} | {a['localized']} / {b['localized']} | {100 * a['right'] / n:.1f} / "
            f"{100 * b['right'] / n:.1f} % | {a['wrong']} / {b['wrong']} | {s['right_only_before']} / "
            f"{s['right_only_after']} | {a['median_t_cm']:.2f} cm, {a['median_r_deg']:.3f}° / "
            f"{b['median_t_cm']:.2f} cm, {b['median_r_deg']:.3f}° | {a['p50_ms']:.0f} / {a['p95_ms']:.0f}"
            f" -> {b['p50_ms']:.0f} / {b['p95_ms']:.0f} | {b['p50_ms'] / a['p50_ms']:.2f}, "
            f"{b['p95_ms'] / a['p95_ms']:.2f} |")


HEADER = ("| set | queries | localized | (5 cm, 2°) | wrong | right only before / after | "
          "median t, R | p50 / p95 ms | after / before p50, p95 |\n|---|---|---|---|---|---|---|---|---|")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("before")
    ap.add_argument("after")
    ap.add_argument("--row", default="ours", help="the eval row to pair (default: ours)")
    ap.add_argument("--name", default=None, help="the set's name in the table (default: AFTER_DIR)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    s = summary(queries(args.before, args.row), queries(args.after, args.row))
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        print(HEADER)
        print(markdown(args.name or Path(args.after).name, s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
