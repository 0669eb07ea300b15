"""Recall within (5 cm, 2 deg) and wrong-but-localized per min_confidence threshold, from
bench/calibrate_dump.py dumps (the verdict's gates as the engine applies them).

    python bench/results/confidence-heldout-s8/report.py DUMP_DIR OUT_DIR SET...
"""
import json
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import calibrate_fit as cf  # noqa: E402
from cloudvision_vps.server.engine import calibration as cal  # noqa: E402

CFG = cf.verdict_config()
THRESHOLDS = (0.0, 0.3, 0.5, 0.7, cal.MIN_CONFIDENCE)


def main() -> None:
    dumps, out, sets = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:]
    rows = []
    for s in sets:
        qs = pickle.loads((dumps / f"{s}.pkl").read_bytes())
        for t in THRESHOLDS:
            acc = [r for r in qs if r.get("best") is not None and r.get("score_J") is not None
                   and cf.passes_gate(r, CFG) and r["confidence"] >= t]
            right = sum(bool("dt" in r and np.linalg.norm(r["dt"]) < 0.05
                             and np.degrees(np.linalg.norm(r["dr"])) < 2)
                        for r in acc)
            wrong = sum(not cf.is_correct(r, cal) for r in acc)
            rows.append({"set": s, "queries": len(qs), "min_confidence": t, "localized": len(acc),
                         "right_5cm_2deg": right, "wrong": wrong})
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(rows, indent=1))
    head = "| set | queries | " + " | ".join(f"t = {t:g}" for t in THRESHOLDS) + " |"
    lines = [head, "|---|---|" + "---|" * len(THRESHOLDS)]
    for s in sets:
        cells = [f"{100 * r['right_5cm_2deg'] / r['queries']:.1f} % ({r['wrong']} / {r['localized']})"
                 for r in rows if r["set"] == s]
        lines.append(f"| {s} | {rows[[r['set'] for r in rows].index(s)]['queries']} | " + " | ".join(cells) + " |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
