"""Shared helpers of the performance harness: machine state, percentiles, accuracy, tables.

Every section records the load average before and after it runs (``os.getloadavg``): on a
shared machine the latencies scale with it, so a number without it means little.
"""
from __future__ import annotations

import json
import math
import os
import platform
import resource
import time
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

#: The issue's targets (issue 8), used to print "met" / the distance to each.
TARGETS = {
    "latency_p50_ms": 100.0,
    "latency_p95_ms": 200.0,
    "throughput_rps": 15.0,
    "scale_latency_growth": 0.10,  # total latency 1k -> 100k images, relative
    "memory_per_image_mb": 1.0,
    "ingest_s_per_image": 0.2,
    "latency_ratio_vs_sift": 0.5,
    # issue #18: ratios from one run, whatever the machine's speed
    "latency_p50_vs_sift": 0.7,        # HTTP-free, in process, same queries (stretch 0.5)
    "latency_p95_vs_sift": 1.0,
    "cpu_vs_dense_pass": 1.5,          # engine CPU per query (p50) / one dense pass (p50)
    "throughput_vs_cpu_bound": 0.9,    # req/s / (2000 / engine CPU ms per query, mean)
    "ingest_vs_query_cpu": 1.5,        # ingest CPU per database image / query CPU (p50)
}

#: (metres, degrees) thresholds reported with every latency number.
ACCURACY_THRESHOLDS = ((0.01, 1.0), (0.02, 2.0), (0.05, 2.0), (0.05, 5.0), (0.25, 2.0))


def machine() -> dict:
    """What the numbers were measured on (CPU count, affinity, load, Python)."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        affinity = os.cpu_count()
    return {"host": platform.node(), "cpus": os.cpu_count(), "affinity_cpus": affinity,
            "python": platform.python_version(), "loadavg": list(os.getloadavg()),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **code_version()}


def code_version() -> dict:
    """The commit measured and the engine/server files modified in the working tree."""
    import subprocess

    repo = Path(__file__).resolve().parents[2]

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=repo, capture_output=True, text=True,
                                  timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    dirty = [line[3:] for line in git("status", "--porcelain", "--", "server").splitlines() if line]
    return {"commit": git("rev-parse", "HEAD").strip(), "modified_server_files": dirty}


def loadavg() -> float:
    """1-minute load average."""
    return float(os.getloadavg()[0])


def percentiles(values: Sequence[float], qs=(50, 95, 99)) -> dict:
    """{"p50": ..., "p95": ..., "p99": ..., "mean": ..., "n": ...} of ``values`` (ms)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    out = {f"p{q}": float(np.percentile(v, q)) if len(v) else float("nan") for q in qs}
    out["mean"] = float(v.mean()) if len(v) else float("nan")
    out["n"] = int(len(v))
    return out


def stage_percentiles(timings: Iterable[dict], qs=(50, 95)) -> dict:
    """Per stage name: percentiles over the queries (a stage missing in a query counts 0)."""
    timings = list(timings)
    names = list(dict.fromkeys(k for t in timings for k in t))
    return {k: percentiles([float(t.get(k, 0.0)) for t in timings], qs) for k in names}


#: Engine stage names (``LocalizationResult.timings_ms``) -> the issue's stage names.
STAGE_GROUPS = {
    "decode": ("decode",),
    "retrieval": ("retrieve",),
    "features": ("extract", "init"),   # dense network pass + sparse keypoints / PnP init
    "alignment": ("select", "align"),  # point selection + Levenberg-Marquardt
    "verdict": ("verify",),
}


def grouped_stages(timings_ms: dict) -> dict:
    """One query's timings (engine stage names, plus the server's ``decode`` / ``total``)
    -> the issue's stages: decode, retrieval, features, alignment, verdict."""
    return {g: float(sum(timings_ms.get(k, 0.0) for k in keys)) for g, keys in STAGE_GROUPS.items()}


def accuracy(errors_t_m: Sequence[float], errors_r_deg: Sequence[float]) -> dict:
    """Median errors and recall at ``ACCURACY_THRESHOLDS`` (failures count as infinite)."""
    from cloudvision_vps.geometry import recall_table

    t = recall_table([float(x) for x in errors_t_m], [float(x) for x in errors_r_deg],
                     ACCURACY_THRESHOLDS)
    return {"n": t["n"], "median_t_cm": 100.0 * t["median_t_m"], "median_r_deg": t["median_r_deg"],
            "recall": t["recall"], "failed": int(sum(not math.isfinite(x) for x in errors_t_m))}


def rss_mb(pid: int | None = None) -> float:
    """Resident set size (VmRSS) of ``pid`` (this process by default), MiB."""
    path = Path(f"/proc/{pid or 'self'}/status")
    for line in path.read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def finite(v):
    """JSON-able copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, np.ndarray):
        return finite(v.tolist())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(path: Path, doc: dict) -> Path:
    path.write_text(json.dumps(finite(doc), indent=1, allow_nan=False))
    return path


def md_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A Markdown table; floats shown with 3 significant digits (1 decimal above 100)."""
    def cell(x):
        if x is None:
            return "-"
        if isinstance(x, float):
            if not math.isfinite(x):
                return "-"
            return f"{x:.1f}" if abs(x) >= 100 else f"{x:.3g}"
        return str(x)

    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|"]
    lines += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def verdict(value: float | None, target: float, higher_is_better: bool = False) -> str:
    """"met" or the distance to the target as a factor ("3.2x over")."""
    if value is None or not math.isfinite(value):
        return "not measured"
    ok = value >= target if higher_is_better else value <= target
    if ok:
        return "met"
    factor = target / value if higher_is_better else value / target
    return f"missed ({factor:.2g}x {'short' if higher_is_better else 'over'})"


class Stopwatch:
    """Wall time and load average of one section."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.load_start = loadavg()

    def done(self) -> dict:
        return {"wall_s": time.perf_counter() - self.t0, "loadavg_start": self.load_start,
                "loadavg_end": loadavg()}
