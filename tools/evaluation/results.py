"""Per-query records, the Table I summary of a row, and the Markdown / JSON / plot writers.

Metrics follow CONVENTIONS.md (``cloudvision_vps.geometry.metrics``): translation error between
camera centres, rotation error arccos((tr(R_true^T R_est) - 1) / 2) with the true rotation
projected onto SO(3); a query without an estimate is a failure with infinite error and stays
in every statistic (medians and recalls are over all queries).

Retrieval recall@1: the top-1 retrieved database image is correct when its camera is within
``RETRIEVAL_MAX_T_M`` metres and ``RETRIEVAL_MAX_R_DEG`` degrees of the query's true pose.
A row that retrieves nothing for a query counts that query as a retrieval miss.

Latency: wall-clock time of the row's ``localize`` call alone (the query image is decoded
before the clock starts; map ingest is not included).

Trust (``trust``): a *wrong-but-localized* query has a pose more than ``WRONG_T_M`` metres or
``WRONG_R_DEG`` degrees off; its rate is over the localized queries. The precision-recall
curve sweeps a threshold over the row's reported confidence (``confidence_of``: the engine's
``confidence``, SIFT + PnP's inlier count, the retrieval score): a query is accepted when it is
localized with a confidence >= the threshold; precision = accepted and right (within the wrong
threshold) / accepted, recall = accepted and right / all queries. Negatives (images of another
place) are all wrong: their localized rate is reported, and each curve point counts the
negatives accepted at its threshold.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from cloudvision_vps.geometry import Pose, RECALL_THRESHOLDS, pose_errors, recall_table

RETRIEVAL_MAX_T_M = 2.0
RETRIEVAL_MAX_R_DEG = 30.0
WRONG_T_M = 0.25  # a localized pose further off than this (or WRONG_R_DEG) is a false positive
WRONG_R_DEG = 5.0


@dataclass
class QueryRecord:
    """The outcome of one row on one query."""

    name: str
    T_map_cam_true: Pose
    T_map_cam_est: Pose | None
    latency_ms: float
    top1: str | None = None  # name of the top-1 retrieved database image
    top1_correct: bool | None = None
    info: dict = field(default_factory=dict)  # timings_ms, inliers, message, ...

    @property
    def errors(self) -> tuple[float, float]:
        """(translation m, rotation deg); (inf, inf) for a failed query or a negative."""
        if self.T_map_cam_true is None:
            return float("inf"), float("inf")
        return pose_errors(self.T_map_cam_est, self.T_map_cam_true)

    def to_json(self) -> dict:
        et, er = self.errors
        est = self.T_map_cam_est
        return {
            "name": self.name,
            "status": "localized" if est is not None else "failed",
            "error_t_m": et if math.isfinite(et) else None,
            "error_r_deg": er if math.isfinite(er) else None,
            "T_map_cam_est": _pose_json(est) if est is not None else None,
            "T_map_cam_true": _pose_json(self.T_map_cam_true) if self.T_map_cam_true else None,
            "latency_ms": self.latency_ms,
            "top1": self.top1,
            "top1_correct": self.top1_correct,
            "info": _jsonable(self.info),
        }


@dataclass
class RowResult:
    """All queries of one Table I row."""

    key: str  # "ours", "raw", "sfm", "sift", "retrieval"
    label: str  # "ours (LiDAR map)", ...
    records: list[QueryRecord]
    map_points: int | None = None  # points in the row's 3D map (None: the row uses none)
    metadata: dict = field(default_factory=dict)
    negatives: list[QueryRecord] | None = None  # records on images of another place

    def summary(self, thresholds: Sequence[tuple[float, float]] = RECALL_THRESHOLDS) -> dict:
        """Table I numbers for this row (see ``summarise``) and its ``trust`` numbers."""
        return {**summarise(self.records, self.map_points, thresholds),
                "trust": trust(self.records, self.negatives)}


def retrieval_correct(T_db: Pose, T_query: Pose, max_t_m: float = RETRIEVAL_MAX_T_M,
                      max_r_deg: float = RETRIEVAL_MAX_R_DEG) -> bool:
    """Is a retrieved database camera within (max_t_m, max_r_deg) of the query's true pose?"""
    dt, dr = pose_errors(T_db, T_query)
    return bool(dt <= max_t_m and dr <= max_r_deg)


def summarise(records: Sequence[QueryRecord], map_points: int | None = None,
              thresholds: Sequence[tuple[float, float]] = RECALL_THRESHOLDS) -> dict:
    """-> dict with n, failed, median_t_cm, median_r_deg, recall (fractions per threshold key,
    e.g. "5cm_2deg"), map_points_M, retrieval_recall1 (fraction or None), p50_latency_ms."""
    errs = np.array([r.errors for r in records], dtype=np.float64).reshape(-1, 2)
    table = recall_table(errs[:, 0], errs[:, 1], thresholds)
    for key in ("5cm_2deg", "5cm_5deg"):  # Table I columns, always present
        if key not in table["recall"]:
            t, d = (0.05, 2.0) if key == "5cm_2deg" else (0.05, 5.0)
            table["recall"][key] = recall_table(errs[:, 0], errs[:, 1], [(t, d)])["recall"][key]
    judged = [r.top1_correct for r in records if r.top1_correct is not None]
    has_retrieval = any(r.top1 is not None for r in records) or bool(judged)
    lat = [r.latency_ms for r in records]
    return {
        "n": len(records),
        "failed": int(sum(r.T_map_cam_est is None for r in records)),
        "median_t_cm": table["median_t_m"] * 100.0,
        "median_r_deg": table["median_r_deg"],
        "recall": table["recall"],
        "map_points_M": map_points / 1e6 if map_points is not None else None,
        # a query whose row retrieved nothing counts as a miss
        "retrieval_recall1": (sum(bool(r.top1_correct) for r in records) / len(records)
                              if has_retrieval and records else None),
        "p50_latency_ms": float(np.median(lat)) if lat else float("nan"),
    }


def confidence_of(record: QueryRecord) -> tuple[float, str]:
    """(confidence, what it is) of a record: ``info["confidence"]`` (the engine), else
    ``num_inliers`` (SIFT + PnP), else ``score`` (retrieval); (nan, "none") without any."""
    for key in ("confidence", "num_inliers", "score"):
        v = record.info.get(key)
        if v is not None and isinstance(v, (int, float, np.integer, np.floating)):
            return float(v), key
    return float("nan"), "none"


def _is_wrong(record: QueryRecord) -> bool:
    et, er = record.errors
    return bool(et > WRONG_T_M or er > WRONG_R_DEG)


def pr_curve(records: Sequence[QueryRecord], negatives: Sequence[QueryRecord] | None = None) -> list[dict]:
    """Precision-recall over the confidence (see the module doc): one point per distinct
    confidence of a localized query, highest first, with ``threshold``, ``accepted``,
    ``right``, ``precision``, ``recall`` and ``negatives_accepted``."""
    loc = [r for r in records if r.T_map_cam_est is not None]
    conf = np.array([confidence_of(r)[0] for r in loc], dtype=np.float64)
    conf = np.where(np.isfinite(conf), conf, -np.inf)
    right = np.array([not _is_wrong(r) for r in loc], dtype=bool)
    neg = np.array([confidence_of(r)[0] for r in (negatives or []) if r.T_map_cam_est is not None])
    neg = np.where(np.isfinite(neg), neg, -np.inf)
    n = max(len(records), 1)
    points = []
    for thr in np.unique(conf)[::-1]:
        acc = conf >= thr
        k, good = int(acc.sum()), int((acc & right).sum())
        points.append({"threshold": float(thr), "accepted": k, "right": good,
                       "precision": good / k, "recall": good / n,
                       "negatives_accepted": int((neg >= thr).sum())})
    return points


def recall_at_precision(curve: Sequence[dict], precision: float) -> tuple[float, float | None]:
    """(highest recall with precision >= ``precision`` and no negative accepted, its
    threshold); (0, None) if no threshold reaches it."""
    ok = [p for p in curve if p["precision"] >= precision and p["negatives_accepted"] == 0]
    if not ok:
        return 0.0, None
    best = max(ok, key=lambda p: (p["recall"], p["threshold"]))
    return best["recall"], best["threshold"]


def trust(records: Sequence[QueryRecord], negatives: Sequence[QueryRecord] | None = None) -> dict:
    """False-positive numbers of a row (see the module doc)."""
    loc = [r for r in records if r.T_map_cam_est is not None]
    wrong = [r.name for r in loc if _is_wrong(r)]
    kinds = {confidence_of(r)[1] for r in loc} or {"none"}
    curve = pr_curve(records, negatives)
    out = {
        "wrong_threshold": {"t_m": WRONG_T_M, "r_deg": WRONG_R_DEG},
        "localized": len(loc),
        "wrong_localized": len(wrong),
        "wrong_localized_rate": len(wrong) / len(loc) if loc else 0.0,
        "wrong_names": wrong,
        "confidence": "/".join(sorted(kinds)),
        "pr_curve": curve,
        "recall_at_precision": {f"{p:g}": dict(zip(("recall", "threshold"), recall_at_precision(curve, p)))
                                for p in (1.0, 0.995, 0.99)},
    }
    if negatives is not None:
        k = sum(r.T_map_cam_est is not None for r in negatives)
        out["negatives"] = {"n": len(negatives), "localized": k,
                            "localized_rate": k / len(negatives) if negatives else 0.0}
    return out


# --------------------------------------------------------------------------- writers
COLUMNS = (
    "Method", "Median transl. (cm)", "Median rot. (deg)", "(5 cm, 2°) %", "(5 cm, 5°) %",
    "Map points (M)", "Retrieval R@1 %", "p50 latency (ms)", "Failed",
)


def markdown_table(rows: Sequence[RowResult]) -> str:
    """The Table I rows as a Markdown table (one line per row, a header and a rule)."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join(["---"] + ["---:"] * (len(COLUMNS) - 1)) + "|"]
    for row in rows:
        s = row.summary()
        cells = [
            row.label,
            _num(s["median_t_cm"], 2),
            _num(s["median_r_deg"], 3),
            _num(100 * s["recall"]["5cm_2deg"], 1),
            _num(100 * s["recall"]["5cm_5deg"], 1),
            "-" if s["map_points_M"] is None else _millions(s["map_points_M"]),
            "-" if s["retrieval_recall1"] is None else _num(100 * s["retrieval_recall1"], 1),
            _num(s["p50_latency_ms"], 1),
            f"{s['failed']}/{s['n']}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def detail_table(rows: Sequence[RowResult]) -> str:
    """Every recall of the real benchmarks, the localized and wrong-but-localized counts."""
    keys = [("1cm_1deg", "(1 cm, 1°)"), ("2cm_2deg", "(2 cm, 2°)"), ("5cm_2deg", "(5 cm, 2°)"),
            ("5cm_5deg", "(5 cm, 5°)")]
    head = (["Method", "Median t (cm)", "Median R (deg)"] + [f"{lab} %" for _, lab in keys]
            + ["Localized", f"Wrong (> {WRONG_T_M * 100:g} cm / {WRONG_R_DEG:g}°)", "p50 latency (ms)"])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for row in rows:
        s = row.summary()
        tr = s["trust"]
        cells = ([row.label, _num(s["median_t_cm"], 2), _num(s["median_r_deg"], 3)]
                 + [_num(100 * s["recall"].get(k, float("nan")), 1) for k, _ in keys]
                 + [f"{tr['localized']}/{s['n']}",
                    f"{tr['wrong_localized']} ({100 * tr['wrong_localized_rate']:.1f} %)",
                    _num(s["p50_latency_ms"], 1)])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def trust_table(rows: Sequence[RowResult]) -> str:
    """False positives per row: wrong-but-localized, negatives, recall at a precision."""
    head = ["Method", "Confidence", "Wrong-but-localized", "Negatives localized",
            "Recall @ precision 1.0 (thr)", "@ 0.995 (thr)", "@ 0.99 (thr)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for row in rows:
        tr = trust(row.records, row.negatives)
        neg = tr.get("negatives")
        cells = [row.label, tr["confidence"],
                 f"{tr['wrong_localized']}/{tr['localized']} ({100 * tr['wrong_localized_rate']:.1f} %)",
                 "-" if neg is None else f"{neg['localized']}/{neg['n']}"]
        for p in ("1", "0.995", "0.99"):
            r = tr["recall_at_precision"][p]
            thr = "-" if r["threshold"] is None else f"{r['threshold']:.3g}"
            cells.append(f"{100 * r['recall']:.1f} % ({thr})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired(base: RowResult, other: RowResult, t_m: float = 0.05, r_deg: float = 2.0) -> dict:
    """Per-query comparison of two rows on the same queries: how many are within (t_m, r_deg)
    in both / only one, the median paired change of the errors over the queries both
    localized, and the p50 latency ratio other / base."""
    b = {r.name: r for r in base.records}
    pairs = [(b[r.name], r) for r in other.records if r.name in b]
    ok = lambda rec: rec.errors[0] <= t_m and rec.errors[1] <= r_deg  # noqa: E731
    both = [(x, y) for x, y in pairs if x.T_map_cam_est is not None and y.T_map_cam_est is not None]
    dt = [100 * (y.errors[0] - x.errors[0]) for x, y in both]
    dr = [y.errors[1] - x.errors[1] for x, y in both]
    lat = lambda rows: float(np.median([r.latency_ms for r in rows])) if rows else float("nan")  # noqa: E731
    return {
        "n": len(pairs), "threshold": f"{t_m * 100:g}cm_{r_deg:g}deg",
        "both": sum(ok(x) and ok(y) for x, y in pairs), "only_base": sum(ok(x) and not ok(y) for x, y in pairs),
        "only_other": sum(ok(y) and not ok(x) for x, y in pairs),
        "both_localized": len(both),
        "median_delta_t_cm": float(np.median(dt)) if dt else float("nan"),
        "median_delta_r_deg": float(np.median(dr)) if dr else float("nan"),
        "p50_latency_ratio": lat(other.records) / lat(base.records),
    }


def paired_table(rows: Sequence[RowResult]) -> str:
    """Each variant row against its base row, per query (see ``paired``)."""
    by_key = {r.key: r for r in rows}
    head = ["Variant", "vs", "(5 cm, 2°) both", "only base", "only variant",
            "median Δt (cm)", "median ΔR (deg)", "p50 latency ratio"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|"]
    for r in rows:
        base = by_key.get(r.metadata.get("variant_of", ""))
        if base is None:
            continue
        c = paired(base, r)
        lines.append("| " + " | ".join([
            r.label, base.label, str(c["both"]), str(c["only_base"]), str(c["only_other"]),
            _num(c["median_delta_t_cm"], 3), _num(c["median_delta_r_deg"], 4),
            _num(c["p50_latency_ratio"], 2)]) + " |")
    return "\n".join(lines)


def _millions(x: float) -> str:
    """3 decimals, or 3 significant digits for maps under 10 000 points."""
    return f"{x:.3f}" if x >= 0.01 or x == 0 else f"{x:.3g}"


def _num(x: float, digits: int) -> str:
    if x is None or not math.isfinite(x):
        return "inf" if x is not None and x > 0 else "-"
    return f"{x:.{digits}f}"


def results_json(rows: Sequence[RowResult], metadata: dict | None = None) -> dict:
    """JSON-able dict: metadata, the definitions used, and per row its summary and queries."""
    return {
        "metadata": _jsonable(metadata or {}),
        "definitions": {
            "translation_error": "distance between estimated and true camera centres (m)",
            "rotation_error": "arccos((trace(R_true^T R_est) - 1) / 2), degrees, R_true projected onto SO(3)",
            "failed_query": "no estimate: infinite error, counted in medians and recalls",
            "retrieval_recall1": f"top-1 database camera within {RETRIEVAL_MAX_T_M} m and "
                                 f"{RETRIEVAL_MAX_R_DEG} deg of the query's true pose",
            "latency": "wall-clock time of the localize call (decoded image in, pose out)",
            "wrong_localized": f"localized with an error > {WRONG_T_M} m or > {WRONG_R_DEG} deg; rate over "
                               "the localized queries",
            "pr_curve": "threshold over the confidence: accepted = localized with confidence >= it; "
                        "precision = right / accepted, recall = right / all queries",
        },
        "rows": [
            {"key": r.key, "label": r.label, "map_points": r.map_points,
             "metadata": _jsonable(r.metadata), "summary": _jsonable(r.summary()),
             "paired": (_jsonable(paired(next(b for b in rows if b.key == r.metadata["variant_of"]), r))
                        if r.metadata.get("variant_of") in {b.key for b in rows} else None),
             "queries": [q.to_json() for q in r.records],
             "negatives": None if r.negatives is None else [q.to_json() for q in r.negatives]}
            for r in rows
        ],
    }


def write_outputs(rows: Sequence[RowResult], out: str | Path, metadata: dict | None = None) -> dict[str, Path]:
    """Write ``table.md``, ``results.json`` and ``cdf.png`` into ``out``; return their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"table": out / "table.md", "json": out / "results.json", "plot": out / "cdf.png"}
    paired_md = ("\n" + paired_table(rows) + "\n") if any("variant_of" in r.metadata for r in rows) else ""
    paths["table"].write_text(markdown_table(rows) + "\n\n" + detail_table(rows) + "\n\n"
                              + trust_table(rows) + "\n" + paired_md)
    paths["json"].write_text(json.dumps(results_json(rows, metadata), indent=1, allow_nan=False) + "\n")
    plot_cdf(rows, paths["plot"])
    return paths


def plot_cdf(rows: Sequence[RowResult], path: str | Path) -> Path:
    """Cumulative error curves (translation, rotation) per row, like the paper's figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    grid_t = np.logspace(-2, 2.5, 500)  # cm
    grid_r = np.logspace(-3, 1.5, 500)  # deg
    for row in rows:
        errs = np.array([r.errors for r in row.records], dtype=np.float64).reshape(-1, 2)
        n = max(len(errs), 1)
        et, er = np.sort(errs[:, 0] * 100.0), np.sort(errs[:, 1])
        axes[0].plot(grid_t, 100.0 * np.searchsorted(et, grid_t, side="right") / n, label=row.label)
        axes[1].plot(grid_r, 100.0 * np.searchsorted(er, grid_r, side="right") / n, label=row.label)
    for ax, xlabel, mark in ((axes[0], "translation error (cm)", 5.0), (axes[1], "rotation error (deg)", 2.0)):
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("queries within (%)")
        ax.set_ylim(0, 101)
        ax.axvline(mark, color="0.7", lw=0.8, ls="--")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


# --------------------------------------------------------------------------- helpers
def _pose_json(T: Pose) -> dict:
    q = T.quat_xyzw()
    return {"t": [float(x) for x in T.t], "q": dict(zip("xyzw", (float(x) for x in q)))}


def _jsonable(x):
    """Make nested dicts/lists of numpy scalars/arrays JSON-safe (non-finite floats -> None)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, Pose):
        return _pose_json(x)
    if isinstance(x, (str, int, bool)) or x is None:
        return x
    return str(x)
