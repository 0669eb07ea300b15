"""Fit the covariance's whole-view share and the confidence on the synthetic worlds; check
both on the real sets (``server/engine/calibration.py`` holds what this prints).

    python bench/calibrate_fit.py DUMP.pkl ... --out bench/results/calibration [--check]
        [--deployment HELD_OUT.pkl] [--map-noise SET=POSE_CONSISTENCY.json ...]

DUMPs come from ``bench/calibrate_dump.py``; a set whose name starts with ``7scenes`` or
``tum`` (or ``neg-`` followed by one of them) is real: it is only checked, never fitted.
``--check``: fit nothing, evaluate the constants in ``calibration.py`` as they are.

Covariance (``lm.pose_covariance``): the one number fitted is ``COV_COMMON_RATIO`` (mean
NEES of the 6-DoF pose = 6 over the right poses the engine localized on the synthetic
worlds); the real sets only check it. Their NEES adds the ground truth's own error to the
predicted covariance (and is also reported without it):

- 7-Scenes (KinectFusion poses): isotropic, RMS 1 cm / 0.5 deg (``GT_NOISE``);
- TUM fr1-rpy (mocap): motion-dependent. A time-stamp error tau between the mocap and the
  colour image moves the ground truth by ``tau xi`` (``xi`` its twist at the query from
  ``groundtruth.txt``, recorded by ``calibrate_dump.py``): covariance ``TUM_STAMP_S^2 xi
  xi^T``, ``TUM_STAMP_S`` = 8 ms, the RMS of the 5-10 ms offset the dataset README measured
  (its rotation errors agree best with the ground truth read 5-10 ms earlier), plus
  ``TUM_MOCAP`` (1 mm, 0.1 deg RMS, assumed) for the mocap itself. A second row adds the same
  for the map's reference images (their poses come from the same mocap), as if independent.

The map's pose noise (``map build``'s ``pose_consistency``, mapstore/build/consistency.py),
which the engine adds to every result's covariance, is added to the model: from the dump
(``map_pose_noise``, recorded by ``calibrate_dump.py``) or from ``--map-noise SET=FILE`` (that
JSON, or a map's metadata.json holding it) for dumps made before it. On a real set whose
ground truth comes from the same source as the map's poses (TUM: one mocap), a further row
takes the ground truth's own error to be as large as the map frames' (``+ map noise as GT``).

Also: the former model (a constant floor, ``CONFIDENCE_COV_FLOOR_PX``, which the
confidence's ``log_sigma_t`` still uses) and, per real set, the isotropic error beyond the
model and the ground truth's noise that a block NEES of 3 would need.
Confidence: logistic regression (L2, scipy) of "pose within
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
#: TUM when a row has no recorded twist (old dumps): 5-10 ms of offset at 78 deg/s ~0.4 deg
GT_NOISE = {"7scenes": (0.01, 0.5), "tum": (0.005, 0.4)}
#: TUM: RMS time-stamp error between mocap and colour image (s) and the mocap's own error
TUM_STAMP_S = 0.008
TUM_MOCAP = (0.001, 0.1)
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
                                 cal.COV_CELL_PX, cal.CONFIDENCE_COV_FLOOR_PX)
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


def verdict_config() -> SimpleNamespace:
    """The verdict's thresholds as ``features`` / ``passes_gate`` read them (``verify``'s
    constants since 2026-12-17, engine keys before)."""
    from cloudvision_vps.server.engine import verify

    return SimpleNamespace(min_support=verify.MIN_SUPPORT, sparse_fraction=verify.SPARSE_FRACTION,
                           sparse_min_inliers=verify.SPARSE_MIN_INLIERS,
                           sparse_accept=verify.SPARSE_ACCEPT,
                           sparse_min_support=verify.SPARSE_MIN_SUPPORT)


def passes_gate(r: dict, cfg) -> bool:
    """The verdict's support / keypoint gate (``verify.Verifier.__call__``)."""
    from cloudvision_vps.server.engine import verify

    return bool(r["support"] >= cfg.min_support or
                (r["sparse"] >= cfg.sparse_accept and r["support"] >= cfg.sparse_min_support) or
                (r["sparse"] >= verify.STRONG_KEYPOINTS * cfg.sparse_accept
                 and r["support"] >= verify.WEAK_SUPPORT))


# ----------------------------------------------------------------------------- covariance
def cov_terms(r: dict, cell_px: float) -> dict | None:
    """The model's parts (``lm.pose_covariance``) over (camera centre in the map, rotation
    about the map's axes), the frame of the errors ``dt``, ``dr``: the sandwich ``S``, the
    whole-view term per px^2 ``F`` (Ibar^-1) and the per-cell pixel variance ``s2`` of S."""
    from cloudvision_vps.server.engine import lm

    res = SimpleNamespace(success=True, H=r["H"], scores=r["scores"], score_uv=r["score_uv"],
                          score_J=r["score_J"])
    sand = lm.pose_covariance(res, cell_px, 0.0)
    unit = lm.pose_covariance(res, cell_px, 1.0)
    common = lm.pose_covariance(res, cell_px, 0.0, 1.0)
    if sand is None or unit is None or common is None:
        return None
    R = np.asarray(r["T_best"])[:3, :3]
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R  # solver's (v, w) -> camera centre / rotation in the map frame
    F = A @ (unit - sand) @ A.T
    s2 = float(np.trace(np.linalg.solve(unit - sand, common - sand)) / 6.0)  # = s2 Ibar^-1
    return {"S": A @ sand @ A.T, "F": F, "s2": s2}


def model_cov(t: dict, floor_px: float, common: float) -> np.ndarray:
    return t["S"] + (floor_px ** 2 + common * t["s2"]) * t["F"]


def map_noise(r: dict) -> np.ndarray:
    """The map's pose noise of the row's map (camera centre, rotation; zeros: none)."""
    m = r.get("map_pose_noise")
    return np.zeros((6, 6)) if m is None else np.asarray(m, np.float64)


def gt_cov(r: dict, kind: str | None, with_map: bool = False) -> np.ndarray | None:
    """Covariance of the ground truth's own error (module doc): 7-Scenes isotropic; TUM
    ``TUM_STAMP_S^2 xi xi^T`` (xi the ground truth's twist at the query: a time-stamp error
    tau moves its pose by tau xi) plus the mocap floor; ``with_map``: plus the same for the
    map's reference images (their poses come from the same mocap), as if independent."""
    if kind is None:
        return None
    if kind == "tum" and r.get("gt_twist") is not None:
        xi = np.asarray(r["gt_twist"])
        C = TUM_STAMP_S ** 2 * np.outer(xi, xi) + _isotropic(TUM_MOCAP)
        if with_map and r.get("ref_twists"):
            C = C + TUM_STAMP_S ** 2 * np.mean([np.outer(x, x) for x in r["ref_twists"]], 0)
        return C
    return _isotropic(GT_NOISE[kind])


def _isotropic(rms: tuple[float, float]) -> np.ndarray:
    return np.diag([rms[0] ** 2 / 3] * 3 + [np.radians(rms[1]) ** 2 / 3] * 3)


def nees(rows: list[dict], covs: list[np.ndarray]) -> dict:
    e6, et, er = [], [], []
    for r, C in zip(rows, covs):
        e = np.concatenate([r["dt"], r["dr"]])
        e6.append(e @ np.linalg.solve(C, e))
        et.append(r["dt"] @ np.linalg.solve(C[:3, :3], r["dt"]))
        er.append(r["dr"] @ np.linalg.solve(C[3:, 3:], r["dr"]))
    e6, et, er = map(np.asarray, (e6, et, er))
    return {"n": len(e6), "nees6_mean": float(e6.mean()), "nees6_median": float(np.median(e6)),
            "in95_6": float(np.mean(e6 < CHI2_95[6])),
            "nees_t_mean": float(et.mean()), "in95_t": float(np.mean(et < CHI2_95[3])),
            "nees_r_mean": float(er.mean()), "in95_r": float(np.mean(er < CHI2_95[3]))}


def bisect(mean_nees, lo: float = 1e-6, hi: float = 1e3, target: float = 6.0) -> float:
    """The x (log-space bisection) at which the decreasing ``mean_nees(x)`` is ``target``."""
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if mean_nees(mid) > target else (lo, mid)
    return float(np.sqrt(lo * hi))


def covariance_rows(pos: list[dict], common: float) -> list[dict]:
    """Per set (and all synthetic): NEES of the model, of the former model (constant floor
    ``CONFIDENCE_COV_FLOOR_PX``), each with the ground truth's noise added on a real set, and
    how much more isotropic error a real set would need for a mean NEES of 6."""
    from cloudvision_vps.server.engine import calibration as cal

    out = []
    for name in sorted({r["set"] for r in pos}) + ["synthetic (all)"]:
        rs = [r for r in pos if r["set"] == name or (name == "synthetic (all)" and r["real"] is None)]
        if not rs:
            continue
        kind = rs[0]["real"] if name != "synthetic (all)" else None
        new = [model_cov(r["terms"], 0.0, common) + map_noise(r) for r in rs]
        old = [model_cov(r["terms"], cal.CONFIDENCE_COV_FLOOR_PX, 0.0) for r in rs]
        row = {"set": name, "model": nees(rs, new), "before": nees(rs, old),
               "median_dt_mm": float(1e3 * np.median([np.linalg.norm(r["dt"]) for r in rs])),
               "median_dr_deg": float(np.degrees(np.median([np.linalg.norm(r["dr"]) for r in rs])))}
        if kind is not None:
            gts = [gt_cov(r, kind) for r in rs]
            row["model_plus_gt_noise"] = nees(rs, [c + g for c, g in zip(new, gts)])
            row["before_plus_gt_noise"] = nees(rs, [c + g for c, g in zip(old, gts)])
            if kind == "tum":
                gtm = [gt_cov(r, kind, with_map=True) for r in rs]
                row["model_plus_gt_and_map_noise"] = nees(rs, [c + g for c, g in zip(new, gtm)])
                if any(r.get("map_pose_noise") is not None for r in rs):
                    row["model_plus_map_noise_as_gt"] = nees(rs, [c + map_noise(r)
                                                                  for c, r in zip(new, rs)])
            # the isotropic error (RMS 3-D, m and deg) beyond the model and the ground truth's
            # noise that a mean NEES of 3 of the translation / rotation block would need
            cg = [c + g for c, g in zip(new, gts)]
            m = bisect(lambda x: nees(rs, [c + _isotropic((x, 0.0)) for c in cg])["nees_t_mean"],
                       1e-5, 1.0, 3.0)
            d = bisect(lambda x: nees(rs, [c + _isotropic((0.0, x)) for c in cg])["nees_r_mean"],
                       1e-4, 30.0, 3.0)
            row["unexplained_rms_m_deg"] = [m, d]
        out.append(row)
    return out


def reported(pos: list[dict]) -> dict:
    """NEES per set of the covariance the engine reported (the dump's ``covariance``: left
    perturbation of ``T_map_cam``, moved to camera centre / rotation), plus the ground truth's
    noise on a real set: the product's numbers, to compare with the model's rows."""
    from cloudvision_vps.geometry import Pose
    from cloudvision_vps.server.engine.verify import centre_to_left

    out = {}
    for name in sorted({r["set"] for r in pos}):
        rs = [r for r in pos if r["set"] == name and r.get("covariance") is not None]
        if not rs:
            continue
        covs = []
        for r in rs:
            Ji = np.linalg.inv(centre_to_left(Pose.from_matrix(np.asarray(r["T_map_cam"]), check=False)))
            covs.append(Ji @ np.asarray(r["covariance"]) @ Ji.T)
        out[name] = {"reported": nees(rs, covs)}
        if rs[0]["real"]:
            out[name]["reported_plus_gt_noise"] = nees(rs, [c + gt_cov(r, r["real"])
                                                            for c, r in zip(covs, rs)])
    return out


def alternatives(pos: list[dict], syn_pos: list[dict], floor_px: float) -> dict:
    """Other whole-view terms fitted the same way (mean NEES 6 on the synthetic right poses),
    checked on the real sets with the ground truth's noise: a constant floor ``floor_px``
    (the former model, refitted), Kish's design effect on the sandwich, ``(1 + d G) S``, and
    the keypoint inliers' reprojection variance at the chosen pose (an a-posteriori variance
    factor), ``S + k rms_kp^2 Ibar^-1`` (dumps with ``kp_res``)."""
    def design(r, d):
        return (1.0 + d * r["G"]) * r["terms"]["S"]

    for r in pos:
        r["G"] = int(np.max(_cell_index(r)) + 1)
    def keypoints(r, k):  # the keypoint inliers' reprojection variance (px^2 per coordinate)
        return r["terms"]["S"] + k * r["kp_var"] * r["terms"]["F"]

    for r in pos:
        r["G"] = int(np.max(_cell_index(r)) + 1)
        res = r.get("kp_res")
        r["kp_var"] = float(np.mean(np.square(res))) if res is not None and len(res) >= 6 else None
    d = bisect(lambda x: nees(syn_pos, [design(r, x) for r in syn_pos])["nees6_mean"])
    out = {"constant_floor_px": floor_px, "design_effect_rho": d}
    kp_syn = [r for r in syn_pos if r["kp_var"] is not None]
    k = bisect(lambda x: nees(kp_syn, [keypoints(r, x) for r in kp_syn])["nees6_mean"]) if kp_syn else None
    out["keypoint_ratio"] = k
    for name in sorted({r["set"] for r in pos}):
        rs = [r for r in pos if r["set"] == name]
        gts = [gt_cov(r, r["real"]) if r["real"] else np.zeros((6, 6)) for r in rs]
        out[name] = {"constant_floor": nees(rs, [model_cov(r["terms"], floor_px, 0.0) + g
                                                 for r, g in zip(rs, gts)]),
                     "design_effect": nees(rs, [design(r, d) + g for r, g in zip(rs, gts)])}
        kr = [(r, g) for r, g in zip(rs, gts) if r["kp_var"] is not None]
        if k is not None and kr:
            out[name]["keypoint_rms"] = float(np.sqrt(np.median([r["kp_var"] for r, _ in kr])))
            out[name]["keypoint_variance"] = nees([r for r, _ in kr],
                                                  [keypoints(r, k) + g for r, g in kr])
    return out


def deployment(path: str, pos: list[dict], cfg) -> dict:
    """gamma fitted (mean NEES 6, with the ground truth's noise) on the right poses of the
    dump ``path`` (held-out frames of a real map's recording), and the NEES with it of the
    right poses of the real set of the same kind (its queries)."""
    from cloudvision_vps.server.engine import calibration as cal

    held = [r for r in load([path]) if r.get("best") is not None and "dt" in r]
    for r in held:
        r["real"] = real_kind(r["set"])
    held = [r for r in held if is_correct(r, cal) and r.get("localized", passes_gate(r, cfg))]
    for r in held:
        r["terms"] = cov_terms(r, cal.COV_CELL_PX)
    held = [r for r in held if r["terms"] is not None]
    kind = held[0]["real"]

    def covs(rs, g):
        return [model_cov(r["terms"], 0.0, g) + gt_cov(r, kind) for r in rs]

    g = bisect(lambda x: nees(held, covs(held, x))["nees6_mean"], 1e-4, 1e5)
    queries = [r for r in pos if r["set"] == kind]
    return {"set": held[0]["set"], "n": len(held), "common_ratio": g,
            "median_dt_mm": float(1e3 * np.median([np.linalg.norm(r["dt"]) for r in held])),
            "median_dr_deg": float(np.degrees(np.median([np.linalg.norm(r["dr"]) for r in held]))),
            "held_out_with_engine_ratio": nees(held, covs(held, cal.COV_COMMON_RATIO)),
            "queries": nees(queries, covs(queries, g))}


def _cell_index(r: dict) -> np.ndarray:
    from cloudvision_vps.server.engine import calibration as cal, lm

    return lm._cells(r["score_uv"], cal.COV_CELL_PX)[0]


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
    ap.add_argument("--deployment", help="dump of held-out frames of a real map's own recording: "
                                         "gamma fitted on them, checked on that map's queries")
    ap.add_argument("--map-noise", action="append", default=[], metavar="SET=FILE",
                    help="the map's pose noise of a set's map: a pose_consistency JSON or a map's "
                         "metadata.json (for dumps without map_pose_noise)")
    args = ap.parse_args()
    from cloudvision_vps.server.engine import calibration as cal

    cfg = verdict_config()
    rows = [r for r in load(args.dumps) if r.get("best") is not None]
    given = {}
    for spec in args.map_noise:
        name, path = spec.split("=", 1)
        doc = json.loads(Path(path).read_text())
        given[name] = doc.get("pose_consistency", doc)["covariance"]
    for r in rows:
        if r["set"] in given:
            r["map_pose_noise"] = given[r["set"]]
    summary_map_noise = {k: [float(np.sqrt(np.trace(np.asarray(v)[:3, :3]))),
                             float(np.degrees(np.sqrt(np.trace(np.asarray(v)[3:, 3:]))))]
                         for k, v in given.items()}
    for r in rows:
        r["real"] = real_kind(r["set"])
        r["correct"] = is_correct(r, cal)
        r["features"] = features(r, cfg)
    syn = [r for r in rows if r["real"] is None]
    summary: dict = {"dumps": args.dumps, "sets": sorted({r["set"] for r in rows}),
                     "map_noise_rms_m_deg": summary_map_noise}

    # covariance: the right poses the engine localized (what a robot gets; a wrong pose is
    # the confidence's business)
    pos = [r for r in rows if r["correct"] and r.get("score_J") is not None
           and r.get("localized", passes_gate(r, cfg))]
    for r in pos:
        r["terms"] = cov_terms(r, cal.COV_CELL_PX)
    pos = [r for r in pos if r["terms"] is not None]
    syn_pos = [r for r in pos if r["real"] is None]
    fitted = bisect(lambda x: nees(syn_pos, [model_cov(r["terms"], 0.0, x) + map_noise(r)
                                             for r in syn_pos])["nees6_mean"])
    common = cal.COV_COMMON_RATIO if args.check else fitted
    summary["cov_common_ratio_fitted"] = fitted
    former = bisect(lambda x: nees(syn_pos, [model_cov(r["terms"], x, 0.0) for r in syn_pos])
                    ["nees6_mean"])
    summary["cov_common_ratio"] = common
    summary["former_floor_px_refit"] = former  # the constant floor, refitted on these dumps
    cov_rows = covariance_rows(pos, common)
    summary["covariance"] = cov_rows
    summary["reported_covariance"] = reported([r for r in pos if r.get("localized")])
    summary["alternatives"] = alternatives(pos, syn_pos, former)
    if args.deployment:
        summary["deployment"] = deployment(args.deployment, pos, cfg)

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
    print(json.dumps({k: summary[k] for k in ("cov_common_ratio", "cov_common_ratio_fitted",
                                              "former_floor_px_refit",
                                              "confidence", "dense_confidence", "fit_samples",
                                              "expected_wrong_at_threshold",
                                              "wrong_candidates_passing_gate_and_threshold")}, indent=1))
    print(markdown_covariance(summary))
    alt = summary["alternatives"]
    for name, v in alt.items():
        if isinstance(v, dict):
            kp = v.get("keypoint_variance")
            print(f"{name:22s} constant floor {v['constant_floor']['nees6_mean']:8.2f} / "
                  f"{v['constant_floor']['in95_6']:.0%}   design effect "
                  f"{v['design_effect']['nees6_mean']:8.2f} / {v['design_effect']['in95_6']:.0%}"
                  + (f"   keypoint variance {kp['nees6_mean']:8.2f} / {kp['in95_6']:.0%} (RMS "
                     f"{v['keypoint_rms']:.2f} px)" if kp else ""))
    if "deployment" in summary:
        print("deployment", json.dumps(summary["deployment"]))
    for s in per_set:
        print(s)
    for k, v in summary["reliability"].items():
        print(k, v)
    return 0


def markdown_covariance(summary: dict) -> str:
    """The README's NEES table: per set the model and, on a real set, with the ground truth's
    noise added; the former model (constant floor) in the last column."""
    lines = ["| set | right poses | median error | NEES 6-DoF mean (6) / in 95 % | translation "
             "NEES (3) / in 95 % | rotation NEES (3) / in 95 % | before (constant floor): "
             "6-DoF / in 95 % |", "|---|---|---|---|---|---|---|"]
    for row in summary["covariance"]:
        for key, label, old in (("model", "", "before"),
                                ("model_plus_gt_noise", " + GT noise", "before_plus_gt_noise"),
                                ("model_plus_gt_and_map_noise", " + GT and map-pose noise", None),
                                ("model_plus_map_noise_as_gt", " + map noise as GT", None)):
            m = row.get(key)
            if m is None:
                continue
            o = row[old] if old else None
            lines.append(f"| {row['set']}{label} | {m['n']} | {row['median_dt_mm']:.1f} mm, "
                         f"{row['median_dr_deg']:.2f}° | {m['nees6_mean']:.2f} / {m['in95_6']:.0%} | "
                         f"{m['nees_t_mean']:.2f} / {m['in95_t']:.0%} | {m['nees_r_mean']:.2f} / "
                         f"{m['in95_r']:.0%} | "
                         + (f"{o['nees6_mean']:.2f} / {o['in95_6']:.0%} |" if o else "- |"))
    extra = [f"{r['set']}: {r['unexplained_rms_m_deg'][0] * 100:.2f} cm, "
             f"{r['unexplained_rms_m_deg'][1]:.2f}°" for r in summary["covariance"]
             if "unexplained_rms_m_deg" in r]
    if extra:
        lines += ["", "Isotropic error (RMS 3-D) beyond the model and the ground truth's noise "
                  "that a block NEES of 3 would need: " + "; ".join(extra) + "."]
    return "\n".join(lines) + "\n"


def markdown(summary: dict) -> str:
    """The README tables: NEES per set, acceptance before / after, reliability."""
    lines = markdown_covariance(summary).splitlines()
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
