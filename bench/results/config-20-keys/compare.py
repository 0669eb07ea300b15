"""Per-query comparison of two ``cloudvision eval`` results.json files: the pose, status,
errors, top-1, confidence, references, points and message of every query of every row must be
equal. ``python compare.py BEFORE/results.json AFTER/results.json``; exit status 1 on any
difference."""
from __future__ import annotations

import json
import sys

QUERY_FIELDS = ("status", "T_map_cam_est", "error_t_m", "error_r_deg", "top1")
INFO_FIELDS = ("status", "references", "num_points", "confidence", "message")


def compare(before: dict, after: dict) -> list[str]:
    """One line per row, then the total; a row of other keys or queries is a difference."""
    lines, n, same = [], 0, 0
    for ra, rb in zip(before["rows"], after["rows"]):
        qa = {q["name"]: q for q in ra["queries"]}
        qb = {q["name"]: q for q in rb["queries"]}
        if ra["key"] != rb["key"] or qa.keys() != qb.keys():
            lines.append(f"{ra['key']} / {rb['key']}: other rows or queries")
            continue
        diff = [k for k in qa
                if any(qa[k].get(f) != qb[k].get(f) for f in QUERY_FIELDS)
                or any(qa[k].get("info", {}).get(f) != qb[k].get("info", {}).get(f) for f in INFO_FIELDS)]
        n, same = n + len(qa), same + len(qa) - len(diff)
        lines.append(f"{ra['key']}: {len(qa)} queries, {len(qa) - len(diff)} identical {diff[:5]}")
    lines.append(f"{same}/{n} identical (pose, status, confidence, references, points, message)")
    return lines


def main() -> int:
    before, after = (json.load(open(p)) for p in sys.argv[1:3])
    lines = compare(before, after)
    sys.stdout.write("\n".join(lines) + "\n")
    total = lines[-1].split()[0].split("/")
    return 0 if total[0] == total[1] and len(lines) == len(before["rows"]) + 1 else 1


if __name__ == "__main__":
    sys.exit(main())
