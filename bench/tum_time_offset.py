"""How much of the tum-fr1-rpy error is the ground truth's time stamp: re-score an eval's poses
against the motion-capture trajectory read a few milliseconds off the colour time stamps.

    python bench/tum_time_offset.py /tmp/eval/tum/results.json [--tum ../shared/data/tum-fr1-rpy]
        [--offsets-ms 0,-5,-7.5,-10,-15]

The dataset's README: the camera turns at a median 78 deg/s at the query frames, so every
10 ms of error between the mocap and the colour time stamps is worth ~0.8 deg, and estimated
poses agreed best with the ground truth read 5-10 ms earlier. ``groundtruth.txt`` holds the
mocap pose at every colour time stamp; here it is interpolated (slerp for the rotation, linear
for the position) at ``timestamp + offset`` for every localized query of every row of
``results.json`` (a query not localized stays a failure). The engine's poses are unchanged:
this is a sensitivity of the score to the ground truth, reported beside the official score
(offset 0), never instead of it. Prints a table and the JSON.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def rescore(results: dict, groundtruth: Path, offsets_ms: list[float]) -> list[dict]:
    gt = np.loadtxt(groundtruth, comments="#")
    stamps = gt[:, 0]
    slerp = Slerp(stamps, Rotation.from_quat(gt[:, 4:8]))
    out = []
    for row in results["rows"]:
        for off in offsets_ms:
            t_err, r_err = [], []
            for q in row["queries"]:
                if q["status"] != "localized" or q.get("T_map_cam_est") is None:
                    t_err.append(np.inf), r_err.append(np.inf)
                    continue
                name = q["name"]  # a TUM time stamp ("1305031241.093615"), maybe with ".png"/".jpg"
                ts = float(name.rsplit(".", 1)[0] if name.endswith((".png", ".jpg")) else name) + off / 1e3
                R_true = slerp([ts])[0]
                p_true = np.array([np.interp(ts, stamps, gt[:, k]) for k in (1, 2, 3)])
                est = q["T_map_cam_est"]
                R_est = Rotation.from_quat([est["q"][k] for k in "xyzw"])
                r_err.append(np.degrees((R_est.inv() * R_true).magnitude()))
                t_err.append(float(np.linalg.norm(np.asarray(est["t"]) - p_true)))
            t, r = np.asarray(t_err), np.asarray(r_err)
            out.append({"row": row["label"], "offset_ms": off, "median_t_cm": 100 * float(np.median(t)),
                        "median_r_deg": float(np.median(r)),
                        "within_2cm_2deg": float(np.mean((t < 0.02) & (r < 2))),
                        "within_5cm_2deg": float(np.mean((t < 0.05) & (r < 2))),
                        "queries": len(t)})
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", type=Path, help="results.json of `cloudvision eval --tum`")
    p.add_argument("--tum", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/tum-fr1-rpy")
    p.add_argument("--offsets-ms", default="0,-5,-7.5,-10,-15")
    args = p.parse_args()
    rows = rescore(json.loads(args.results.read_text()), args.tum / "groundtruth.txt",
                   [float(x) for x in args.offsets_ms.split(",")])
    lines = ["| row | GT offset (ms) | median t (cm) | median R (deg) | (2 cm, 2°) % | (5 cm, 2°) % |",
             "|---|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['row']} | {r['offset_ms']:g} | {r['median_t_cm']:.2f} | {r['median_r_deg']:.3f} | "
              f"{100 * r['within_2cm_2deg']:.1f} | {100 * r['within_5cm_2deg']:.1f} |" for r in rows]
    print("\n".join(lines))  # noqa: T201 (a bench prints its table)
    print(json.dumps(rows))  # noqa: T201


if __name__ == "__main__":
    main()
