"""Fit the covariance floor and the confidence on the synthetic worlds; check both on the real
sets (``server/engine/calibration.py`` holds what this prints).

    python bench/calibrate_fit.py DUMP.pkl ... --out bench/results/calibration [--check]

DUMPs come from ``bench/calibrate_dump.py``; a set whose name starts with ``7scenes`` or
``tum`` (or ``neg-`` followed by one of them) is real: it is only checked, never fitted.
``--check``: fit nothing, evaluate the constants in ``calibration.py`` as they are.

Covariance: the floor ``COV_FLOOR_PX`` is the one number fitted (mean NEES of the 6-DoF pose
= 6 over the synthetic queries whose pose is right); NEES of the real sets adds the ground
truth's own noise (``GT_NOISE``, isotropic, per axis) to the predicted covariance, and is
also reported without it. Confidence: logistic regression (L2, scipy) of "pose within
(25 cm, 5 deg)" on ``verify.verdict_features``, synthetic queries and cross-map negatives.
Writes ``summary.json``, ``calibration.md`` (tables) and ``reliability.png``.
"""
from __future__ import annotations

import argparse
import json
import pickle
from pathlib import Path
from types import SimpleNamespace

import numpy as np

#: ground-truth noise, RMS of the 3-D error (m, deg): 7-Scenes KinectFusion ~1 cm / 0.5 deg;
#: TUM mocap ~mm, but 5-10 ms of time-stamp offset at 78 deg/s: ~0.4 deg, and ~5 mm
GT_NOISE = {"7scenes": (0.01, 0.5), "tum": (0.005, 0.4)}
CHI2_95 = {3: 7.815, 6: 12.592}
FEATURES = ("support", "log_inliers", "margin", "log_sigma_t")


def real_kind(name: str) -> str | None:
    base = name[4:] if name.startswith("neg-") else name
    return next((k for k in GT_NOISE if base.startswith(k)), None)


def load(paths: list[str]) -> list[dict]:
    rows = []
    for p in paths:
        with open(p, "rb") as f:
            rows += pickle.load(f)
    return rows


def is_correct(r: dict, c) -> bool:
    if r["negative"] or "dt" not in r:
        return False
    return bool(np.linalg.norm(r["dt"]) < c.CORRECT_M and
                np.degrees(np.linalg.norm(r["dr"])) < c.CORRECT_DEG)


def features(r: dict, cfg, best: int | None = None) -> dict | None:
    """``verify.verdict_features`` of the verdict's choice (or of candidate ``best``)."""
    from cloudvision_vps.geometry import Pose
    from cloudvision_vps.server.engine import calibration as cal, lm, verify

    if r.get("best") is None:
        return None
    results = [SimpleNamespace(success=s) for s in r["success"]]
    sparse = r["sparses"] or [0] * len(results)
    ok = verify.candidates(results, sparse, cfg.sparse_fraction, cfg.sparse_min_inliers)
    poses = [Pose.from_matrix(np.asarray(T), check=False) for T in r["poses"]]
    cov = None
    if r.get("score_J") is not None:
        cov = lm.pose_covariance(SimpleNamespace(success=True, H=r["H"], scores=r["scores"],
                                                 score_uv=r["score_uv"], score_J=r["score_J"]),
                                 cal.COV_CELL_PX, cal.COV_FLOOR_PX)
    f = verify.verdict_features(poses, r["supports"], sparse, ok, r["best"] if best is None else best,
                                0.05, 2.0, cov)
    f["candidates"] = len(ok)
    f["ok"] = ok
    return f


def localized_before(r: dict, cfg) -> bool:
    """The verdict of the engine before the calibrated confidence (main ``bd81f6b``,
    ``verify.py:122-129``): the same gates, its formula of support, agreement and keypoint
    inliers >= 0.2, and a covariance from a regular Hessian."""
    f, sup, sp = r["features"], r["support"], r["sparse"]
    ms = max(cfg.min_support, 0.05)
    conf = float(np.clip((sup - 0.5 * ms) / (1.5 * ms), 0.0, 1.0))
    n_ok = f["candidates"]
    if n_ok > 1:
        conf = float(np.clip(conf * (0.8 + 0.2 * f["agreeing"] / (n_ok - 1)) + 0.1 * (f["agreeing"] > 0), 0, 1))
    sparse_ok = sp >= cfg.sparse_accept and sup >= cfg.sparse_min_support
    if sparse_ok:
        conf = max(conf, float(np.clip((sp - 0.5 * cfg.sparse_accept) / (1.5 * cfg.sparse_accept), 0, 1)))
    regular = np.all(np.isfinite(r["H"])) and np.linalg.cond(r["H"]) <= 1e14
    return bool((sup >= cfg.min_support or sparse_ok) and conf >= 0.2 and regular)


def passes_gate(r: dict, cfg) -> bool:
    return bool(r["support"] >= cfg.min_support or
                (r["sparse"] >= cfg.sparse_accept and r["support"] >= cfg.sparse_min_support))


def passes_gate(r: dict, cfg) -> bool:
    return bool(r["support"] >= cfg.min_support or
                (r["sparse"] >= cfg.sparse_accept and r["support"] >= cfg.sparse_min_support))


# ----------------------------------------------------------------------------- covariance
def cov_terms(r: dict, cell_px: float):
    """(sandwich, floor per px^2), both (6, 6) over (camera centre in the map, rotation about
    the map's axes), the frame of the errors ``dt``, ``dr``."""
    from cloudvision_vps.server.engine import lm

    res = SimpleNamespace(success=True, H=r["H"], scores=r["scores"], score_uv=r["score_uv"],
                          score_J=r["score_J"])
    sand = lm.pose_covariance(res, cell_px, 0.0)
    with_floor = lm.pose_covariance(res, cell_px, 1.0)
    if sand is None or with_floor is None:
        return None
    R = np.asarray(r["T_best"])[:3, :3]
    B = np.zeros((6, 6))
    B[:3, :3] = B[3:, 3:] = R  # solver's (v, w) -> camera centre / rotation in the map frame
    old = r["sigma2"] * np.linalg.inv(r["H"])  # the covariance before this model
    return B @ sand @ B.T, B @ (with_floor - sand) @ B.T, B @ old @ B.T


def nees(rows: list[dict], terms: list, floor_px: float, gt: tuple[float, float] | None) -> dict:
    e6, et, er = [], [], []
    for r, (S, F, old) in zip(rows, terms):
        C = old if floor_px is None else S + floor_px ** 2 * F
        if gt is not None:
            C = C + np.diag([(gt[0] ** 2) / 3] * 3 + [np.radians(gt[1]) ** 2 / 3] * 3)
        e = np.concatenate([r["dt"], r["dr"]])
        e6.append(e @ np.linalg.solve(C, e))
        et.append(r["dt"] @ np.linalg.solve(C[:3, :3], r["dt"]))
        er.append(r["dr"] @ np.linalg.solve(C[3:, 3:], r["dr"]))
    e6, et, er = map(np.asarray, (e6, et, er))
    return {"n": len(e6), "nees6_mean": float(e6.mean()), "nees6_median": float(np.median(e6)),
            "in95_6": float(np.mean(e6 < CHI2_95[6])),
            "nees_t_mean": float(et.mean()), "in95_t": float(np.mean(et < CHI2_95[3])),
            "nees_r_mean": float(er.mean()), "in95_r": float(np.mean(er < CHI2_95[3]))}


def fit_floor(rows: list[dict], terms: list) -> float:
    lo, hi = 1e-3, 10.0  # mean NEES falls with the floor: bisection in log space
    for _ in range(60):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if nees(rows, terms, mid, None)["nees6_mean"] > 6.0 else (lo, mid)
    return float(np.sqrt(lo * hi))


# ----------------------------------------------------------------------------- confidence
def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-4) -> np.ndarray:
    from scipy.optimize import minimize

    A = np.hstack([np.ones((len(X), 1)), X])

    def loss(w):
        z = A @ w
        nll = np.sum(np.logaddexp(0.0, z) - y * z) / len(y)
        return nll + l2 * np.sum(w[1:] ** 2)

    def grad(w):
        p = 1.0 / (1.0 + np.exp(-(A @ w)))
        g = A.T @ (p - y) / len(y)
        g[1:] += 2 * l2 * w[1:]
        return g

    return minimize(loss, np.zeros(A.shape[1]), jac=grad, method="L-BFGS-B").x


def reliability(p: np.ndarray, y: np.ndarray, edges=(0, 0.1, 0.3, 0.5, 0.7, 0.9, 0.97, 0.99, 1.0)):
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        m = (p >= a) & ((p < b) | (b == 1.0))
        if m.any():
            out.append({"bin": f"{a:.2f}-{b:.2f}", "n": int(m.sum()), "predicted": float(p[m].mean()),
                        "observed": float(y[m].mean())})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("dumps", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--check", action="store_true", help="evaluate calibration.py as it is")
    args = ap.parse_args()
    from cloudvision_vps.server.engine import EngineConfig, calibration as cal

    cfg = EngineConfig()
    rows = [r for r in load(args.dumps) if r.get("best") is not None]
    for r in rows:
        r["real"] = real_kind(r["set"])
        r["correct"] = is_correct(r, cal)
        r["features"] = features(r, cfg)
    syn = [r for r in rows if r["real"] is None]
    summary: dict = {"dumps": args.dumps, "sets": sorted({r["set"] for r in rows})}

    # covariance: the right poses the support / keypoint gate lets through (what a robot
    # gets; a wrong pose is the confidence's business)
    pos = [r for r in rows if r["correct"] and r.get("score_J") is not None and passes_gate(r, cfg)]
    terms = [cov_terms(r, cal.COV_CELL_PX) for r in pos]
    pos, terms = [r for r, t in zip(pos, terms) if t], [t for t in terms if t]
    syn_pos = [(r, t) for r, t in zip(pos, terms) if r["real"] is None]
    floor = cal.COV_FLOOR_PX if args.check else fit_floor([r for r, _ in syn_pos],
                                                           [t for _, t in syn_pos])
    summary["cov_floor_px"] = floor
    cov_rows = []
    for name in sorted({r["set"] for r in pos}) + ["synthetic (all)"]:
        sel = [(r, t) for r, t in zip(pos, terms)
               if r["set"] == name or (name == "synthetic (all)" and r["real"] is None)]
        if not sel:
            continue
        kind = sel[0][0]["real"] if name != "synthetic (all)" else None
        rs, ts = [r for r, _ in sel], [t for _, t in sel]
        row = {"set": name, "model": nees(rs, ts, floor, None),
               "sandwich_only": nees(rs, ts, 0.0, None),
               "sigma2_inv_H": nees(rs, ts, None, None)}
        if kind is not None:
            row["model_plus_gt_noise"] = nees(rs, ts, floor, GT_NOISE[kind])
            # how much more isotropic error (the GT's scaled up) would make the mean NEES 6
            lo, hi = 1.0, 100.0
            for _ in range(50):
                mid = np.sqrt(lo * hi)
                g = (GT_NOISE[kind][0] * mid, GT_NOISE[kind][1] * mid)
                lo, hi = (mid, hi) if nees(rs, ts, floor, g)["nees6_mean"] > 6.0 else (lo, mid)
            row["gt_noise_for_nees_6"] = [GT_NOISE[kind][0] * lo, GT_NOISE[kind][1] * lo]
        row["median_dt_mm"] = float(1e3 * np.median([np.linalg.norm(r["dt"]) for r in rs]))
        row["median_dr_deg"] = float(np.degrees(np.median([np.linalg.norm(r["dr"]) for r in rs])))
        cov_rows.append(row)
    summary["covariance"] = cov_rows

    # confidence
    X = np.array([[r["features"][k] for k in FEATURES] for r in rows])
    y = np.array([float(r["correct"]) for r in rows])
    is_syn = np.array([r["real"] is None for r in rows])
    # fit on the chosen pose of every synthetic query (the worlds' robot runs, right, and
    # the queries from another synthetic room, wrong); candidates other than the chosen one
    # have no covariance in the dumps
    Xa, ya = X[is_syn], y[is_syn]
    ga = np.array([passes_gate(r, cfg) for r in rows])[is_syn]
    summary["fit_samples"] = {"queries": int(len(ya)), "wrong": int(np.sum(ya == 0)),
                              "wrong_passing_gate": int(np.sum((ya == 0) & ga))}
    if args.check:
        w = np.array([cal.CONFIDENCE_BIAS] + [cal.CONFIDENCE_WEIGHTS[k] for k in FEATURES])
    else:
        w = fit_logistic(Xa, ya)
    pa = 1.0 / (1.0 + np.exp(-np.clip(w[0] + Xa @ w[1:], -50, 50)))
    dense_cols = [i for i, k in enumerate(FEATURES) if k != "log_inliers"]
    if args.check:
        wd = np.array([cal.DENSE_CONFIDENCE_BIAS] + [cal.DENSE_CONFIDENCE_WEIGHTS[FEATURES[i]]
                                                     for i in dense_cols])
    else:  # the engine without keypoints: the dense evidence alone, same samples
        wd = fit_logistic(Xa[:, dense_cols], ya)
    summary["dense_confidence"] = {"bias": float(wd[0]), "weights": {
        FEATURES[i]: float(v) for i, v in zip(dense_cols, wd[1:])}}
    z = w[0] + X @ w[1:]
    p = 1.0 / (1.0 + np.exp(-np.clip(z, -50, 50)))
    regular = np.array([r.get("score_J") is not None for r in rows])  # a covariance exists
    gate = regular & np.array([passes_gate(r, cfg) for r in rows])  # the verdict's gate, unchanged

    def wrong_rate(thr, m):
        acc = m & gate & (p >= thr)
        return float(np.sum(acc & (y == 0)) / max(np.sum(acc), 1)), int(np.sum(acc))

    if args.check:
        thr = cal.MIN_CONFIDENCE
    else:  # lowest threshold with <= 0.5 % wrong among the accepted synthetic queries
        # (the chosen poses) and among the accepted synthetic queries, and at least
        # 0.5 (a localized pose more likely right than wrong also where the data cannot tell)
        thr = 0.999
        for t in np.linspace(0.5, 0.999, 500):
            acc = ga & (pa >= t)
            if (np.sum(acc & (ya == 0)) <= 0.005 * max(np.sum(acc), 1)
                    and wrong_rate(t, is_syn)[0] <= 0.005):
                thr = float(t)
                break
    acc = ga & (pa >= thr)  # what the model itself expects among them: mean 1 - p
    summary["expected_wrong_at_threshold"] = float(np.mean(1 - pa[acc])) if acc.any() else 0.0
    summary["wrong_candidates_passing_gate_and_threshold"] = int(np.sum(acc & (ya == 0)))
    summary["confidence"] = {"bias": float(w[0]), "weights": dict(zip(FEATURES, map(float, w[1:]))),
                             "min_confidence": thr}
    per_set = []
    for name in sorted({r["set"] for r in rows}):
        m = np.array([r["set"] == name for r in rows])
        old = np.array([localized_before(r, cfg) for r in rows])[m]
        new = (gate & (p >= thr))[m]
        right = np.array([r["correct"] and np.linalg.norm(r["dt"]) < 0.05 and
                          np.degrees(np.linalg.norm(r["dr"])) < 2 for r in rows])[m]

        def rec(acc):
            return float(np.mean(acc & right))

        wr, n_acc = wrong_rate(thr, m)
        old_wrong = float(np.sum(old & (y[m] == 0)) / max(old.sum(), 1))
        per_set.append({"set": name, "n": int(m.sum()), "localized_before": int(old.sum()),
                        "localized_after": n_acc, "wrong_localized_before": old_wrong,
                        "wrong_localized_after": wr, "recall_5cm2deg_before": rec(old),
                        "recall_5cm2deg_after": rec(new),
                        "changed_queries": int(np.sum(old != new))})
    summary["acceptance"] = per_set
    summary["reliability"] = {"synthetic": reliability(p[is_syn], y[is_syn]),
                              "real": reliability(p[~is_syn], y[~is_syn])}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "calibration.md").write_text(markdown(summary))
    _plot(out / "reliability.png", p, y, is_syn)
    print(json.dumps({k: summary[k] for k in ("cov_floor_px", "confidence", "dense_confidence",
                                              "fit_samples", "expected_wrong_at_threshold",
                                              "wrong_candidates_passing_gate_and_threshold")}, indent=1))
    for row in cov_rows:
        m = row["model"]
        g = row.get("model_plus_gt_noise")
        print(f"{row['set']:22s} n {m['n']:3d}  NEES6 mean {m['nees6_mean']:6.2f} in95 {m['in95_6']:.2f}"
              f"  t {m['nees_t_mean']:5.2f}/{m['in95_t']:.2f}  r {m['nees_r_mean']:5.2f}/{m['in95_r']:.2f}"
              + (f"  +gt: {g['nees6_mean']:6.2f} in95 {g['in95_6']:.2f} t {g['nees_t_mean']:5.2f}/"
                 f"{g['in95_t']:.2f} r {g['nees_r_mean']:5.2f}/{g['in95_r']:.2f}" if g else "")
              + (f" (NEES 6 at GT noise {row['gt_noise_for_nees_6'][0] * 100:.1f} cm, "
                 f"{row['gt_noise_for_nees_6'][1]:.2f} deg)" if g else "")
              + f"  (sandwich only: {row['sandwich_only']['nees6_mean']:.0f}, "
              f"sigma2 H^-1: {row['sigma2_inv_H']['nees6_mean']:.0f} in95 {row['sigma2_inv_H']['in95_6']:.2f})")
    for s in per_set:
        print(s)
    for k, v in summary["reliability"].items():
        print(k, v)
    return 0


def markdown(summary: dict) -> str:
    """The README tables: NEES per set, acceptance before / after, reliability."""
    lines = ["| set | right poses | median error | NEES 6-DoF mean (expected 6) | in 95 % ellipsoid "
             "| translation NEES (3) / in 95 % | rotation NEES (3) / in 95 % | before: sigma2 H^-1 NEES / in 95 % |",
             "|---|---|---|---|---|---|---|---|"]
    for row in summary["covariance"]:
        for key, label in (("model", ""), ("model_plus_gt_noise", " + GT noise")):
            m = row.get(key)
            if m is None:
                continue
            old = row["sigma2_inv_H"]
            lines.append(f"| {row['set']}{label} | {m['n']} | {row['median_dt_mm']:.1f} mm, "
                         f"{row['median_dr_deg']:.3f}° | {m['nees6_mean']:.2f} | {m['in95_6']:.0%} | "
                         f"{m['nees_t_mean']:.2f} / {m['in95_t']:.0%} | {m['nees_r_mean']:.2f} / "
                         f"{m['in95_r']:.0%} | {old['nees6_mean']:.0f} / {old['in95_6']:.0%} |")
    lines += ["", "| set | queries | localized before / after | wrong-but-localized before / after "
              "| (5 cm, 2°) before / after | decisions changed |", "|---|---|---|---|---|---|"]
    for a in summary["acceptance"]:
        lines.append(f"| {a['set']} | {a['n']} | {a['localized_before']} / {a['localized_after']} | "
                     f"{a['wrong_localized_before']:.1%} / {a['wrong_localized_after']:.1%} | "
                     f"{a['recall_5cm2deg_before']:.1%} / {a['recall_5cm2deg_after']:.1%} | "
                     f"{a['changed_queries']} |")
    lines += ["", "| predicted | synthetic queries (fit): n / observed "
              "| real queries (check): n / observed |", "|---|---|---|"]
    rel = summary["reliability"]
    bins = sorted({b["bin"] for v in rel.values() for b in v})
    for b in bins:
        cells = []
        for key in ("synthetic", "real"):
            hit = [x for x in rel[key] if x["bin"] == b]
            cells.append(f"{hit[0]['n']} / {hit[0]['observed']:.2f} (mean p {hit[0]['predicted']:.2f})"
                         if hit else "-")
        lines.append(f"| {b} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(path: Path, p: np.ndarray, y: np.ndarray, is_syn: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot([0, 1], [0, 1], "k:", lw=1)
    for m, label in ((is_syn, "synthetic (fit)"), (~is_syn, "real (check)")):
        rel = reliability(p[m], y[m])
        if rel:
            ax.plot([b["predicted"] for b in rel], [b["observed"] for b in rel], "o-", label=label)
    ax.set_xlabel("predicted P(within 25 cm, 5 deg)")
    ax.set_ylabel("observed fraction")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
