"""How much of the tum-fr1-rpy error is the ground truth's time stamp: re-score an eval's poses
against the motion-capture trajectory read a few milliseconds off the colour time stamps.

    python bench/tum_time_offset.py /tmp/eval/tum/results.json [--tum ../shared/data/tum-fr1-rpy]
        [--offsets-ms 0,-5,-7.5,-10,-15] [--rate-fit]
    python bench/tum_time_offset.py --floor [--tum ...] [--offsets-ms ...]

The dataset's README: the camera turns at a median 78 deg/s at the query frames, so every
10 ms of error between the mocap and the colour time stamps is worth ~0.8 deg, and estimated
poses agreed best with the ground truth read 5-10 ms earlier. ``groundtruth.txt`` holds the
mocap pose at every colour time stamp; here it is interpolated (slerp for the rotation, linear
for the position) at ``timestamp + offset`` for every localized query of every row of
``results.json`` (a query not localized stays a failure). The engine's poses are unchanged:
this is a sensitivity of the score to the ground truth, reported beside the official score
(offset 0), never instead of it. Prints a table and the JSON.

``--floor`` (no results file): the other way round, the official score of a perfect estimator
if the images were taken ``offset`` from their time stamps: the ground truth read at
``stamp + offset`` scored against the ground truth at the stamp, over ``queries_gt.txt``.
What no estimator can beat while the official ground truth is read at the stamps.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


class _Truth:
    """The motion-capture trajectory of ``groundtruth.txt``: rotation by slerp, position
    linearly, at any time inside it."""

    def __init__(self, groundtruth: Path):
        self.gt = np.loadtxt(groundtruth, comments="#")
        self.stamps = self.gt[:, 0]
        self._slerp = Slerp(self.stamps, Rotation.from_quat(self.gt[:, 4:8]))

    def rotation(self, ts: float) -> Rotation:
        return self._slerp([ts])[0]

    def position(self, ts: float) -> np.ndarray:
        return np.array([np.interp(ts, self.stamps, self.gt[:, k]) for k in (1, 2, 3)])


def _stamp(name: str) -> float:
    """A TUM query name is its time stamp ("1305031241.093615"), maybe with ".png"/".jpg"."""
    return float(name.rsplit(".", 1)[0] if name.endswith((".png", ".jpg")) else name)


def _estimate(q: dict) -> tuple[Rotation, np.ndarray] | None:
    """(R, t) of a localized query's ``T_map_cam_est``, else None."""
    est = q.get("T_map_cam_est")
    if q["status"] != "localized" or est is None:
        return None
    return Rotation.from_quat([est["q"][k] for k in "xyzw"]), np.asarray(est["t"])


def rescore(results: dict, groundtruth: Path, offsets_ms: list[float]) -> list[dict]:
    truth = _Truth(groundtruth)
    out = []
    for row in results["rows"]:
        for off in offsets_ms:
            t_err, r_err = [], []
            for q in row["queries"]:
                est = _estimate(q)
                if est is None:
                    t_err.append(np.inf), r_err.append(np.inf)
                    continue
                ts = _stamp(q["name"]) + off / 1e3
                r_err.append(np.degrees((est[0].inv() * truth.rotation(ts)).magnitude()))
                t_err.append(float(np.linalg.norm(est[1] - truth.position(ts))))
            t, r = np.asarray(t_err), np.asarray(r_err)
            out.append({"row": row["label"], "offset_ms": off, "median_t_cm": 100 * float(np.median(t)),
                        "median_r_deg": float(np.median(r)),
                        "within_2cm_2deg": float(np.mean((t < 0.02) & (r < 2))),
                        "within_5cm_2deg": float(np.mean((t < 0.05) & (r < 2))),
                        "queries": len(t)})
    return out


def rate_fit(results: dict, groundtruth: Path) -> list[dict]:
    """How much of each row's rotation error lies along the camera's angular velocity: the
    error rotation vector in the camera frame, ``log(R_true^T R_est)``, regressed on the
    ground truth's angular velocity ``w`` (camera frame, central difference over +-10 ms) by
    a scalar time ``tau`` (a time-stamp offset: ``R_est ~ R_true(t + tau)``) and by a 3 x 3
    map ``A`` (an offset that differs per axis). Fitted ON the ground truth over the localized
    queries: a diagnostic of where the error is, never a score (recall is over all queries, a
    failure stays one)."""
    truth = _Truth(groundtruth)
    out = []
    for row in results["rows"]:
        E, W, T = [], [], []
        for q in row["queries"]:
            est = _estimate(q)
            if est is None:
                continue
            ts = min(max(_stamp(q["name"]), truth.stamps[0] + 0.01), truth.stamps[-1] - 0.01)
            E.append((truth.rotation(ts).inv() * est[0]).as_rotvec())
            W.append((truth.rotation(ts - 0.01).inv() * truth.rotation(ts + 0.01)).as_rotvec() / 0.02)
            T.append(float(np.linalg.norm(est[1] - truth.position(ts))))
        if len(E) < 6:
            continue
        E, W, T, n = np.asarray(E), np.asarray(W), np.asarray(T), len(row["queries"])
        tau = float((E * W).sum() / (W * W).sum())
        A = np.linalg.lstsq(W, E, rcond=None)[0]
        for label, e in (("as estimated", E), (f"minus tau w (tau {1e3 * tau:.1f} ms)", E - tau * W),
                         ("minus A w (3 x 3)", E - W @ A)):
            r = np.degrees(np.linalg.norm(e, axis=1))
            out.append({"row": row["label"], "rotation_error": label,
                        "median_r_deg": float(np.median(r)),
                        "within_5cm_2deg": float(np.sum((T < 0.05) & (r < 2)) / n),
                        "tau_ms": 1e3 * tau, "A_diag_ms": (1e3 * np.diag(A)).tolist(),
                        "median_rate_deg_s": float(np.degrees(np.median(np.linalg.norm(W, axis=1))))})
    return out


def floor(groundtruth: Path, queries_gt: Path, offsets_ms: list[float]) -> list[dict]:
    """Per offset: the official score of the truth read ``offset`` off the query stamps
    (``--floor`` in the module doc)."""
    truth = _Truth(groundtruth)
    names = [line.split()[0] for line in queries_gt.read_text().splitlines()
             if line.strip() and not line.startswith("#")]
    lo, hi = truth.stamps[0], truth.stamps[-1]
    out = []
    for off in offsets_ms:
        t_err, r_err = [], []
        for name in names:
            ts = _stamp(name)
            tq = min(max(ts + off / 1e3, lo), hi)
            r_err.append(np.degrees((truth.rotation(ts).inv() * truth.rotation(tq)).magnitude()))
            t_err.append(float(np.linalg.norm(truth.position(tq) - truth.position(ts))))
        t_err, r_err = np.asarray(t_err), np.asarray(r_err)
        out.append({"offset_ms": off, "queries": len(names), "median_t_cm": 100 * float(np.median(t_err)),
                    "median_r_deg": float(np.median(r_err)),
                    "within_5cm_2deg": float(np.mean((t_err < 0.05) & (r_err < 2))),
                    "within_0p7deg": float(np.mean(r_err < 0.7))})
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", type=Path, nargs="?", help="results.json of `cloudvision eval --tum`")
    p.add_argument("--tum", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/tum-fr1-rpy")
    p.add_argument("--offsets-ms", default="0,-5,-7.5,-10,-15")
    p.add_argument("--rate-fit", action="store_true",
                   help="also regress the rotation error on the angular velocity (rate_fit)")
    p.add_argument("--floor", action="store_true",
                   help="the score of a perfect estimator of images taken offset from their stamps")
    args = p.parse_args()
    offsets = [float(x) for x in args.offsets_ms.split(",")]
    if args.floor:
        rows = floor(args.tum / "groundtruth.txt", args.tum / "queries_gt.txt", offsets)
        lines = ["| images taken (ms from the stamp) | median t (cm) | median R (deg) | (5 cm, 2°) % | R < 0.7° % |",
                 "|---:|---:|---:|---:|---:|"]
        lines += [f"| {r['offset_ms']:g} | {r['median_t_cm']:.2f} | {r['median_r_deg']:.3f} | "
                  f"{100 * r['within_5cm_2deg']:.1f} | {100 * r['within_0p7deg']:.1f} |" for r in rows]
        print("\n".join(lines))  # noqa: T201
        print(json.dumps(rows))  # noqa: T201
        return
    if args.results is None:
        p.error("a results.json, or --floor")
    results = json.loads(args.results.read_text())
    rows = rescore(results, args.tum / "groundtruth.txt", offsets)
    lines = ["| row | GT offset (ms) | median t (cm) | median R (deg) | (2 cm, 2°) % | (5 cm, 2°) % |",
             "|---|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['row']} | {r['offset_ms']:g} | {r['median_t_cm']:.2f} | {r['median_r_deg']:.3f} | "
              f"{100 * r['within_2cm_2deg']:.1f} | {100 * r['within_5cm_2deg']:.1f} |" for r in rows]
    print("\n".join(lines))  # noqa: T201 (a bench prints its table)
    print(json.dumps(rows))  # noqa: T201
    if args.rate_fit:
        fits = rate_fit(results, args.tum / "groundtruth.txt")
        lines = ["| row | rotation error | median R of the localized (deg) | (5 cm, 2°) % of all | A diagonal (ms) |",
                 "|---|---|---:|---:|---|"]
        lines += [f"| {f['row']} | {f['rotation_error']} | {f['median_r_deg']:.3f} | "
                  f"{100 * f['within_5cm_2deg']:.1f} | "
                  f"{' / '.join(f'{a:.1f}' for a in f['A_diag_ms'])} |" for f in fits]
        print("\n".join(lines))  # noqa: T201
        print(json.dumps(fits))  # noqa: T201


if __name__ == "__main__":
    main()
