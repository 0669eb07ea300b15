"""Localization metrics as hloc and PixLoc define them.

Translation error: distance between estimated and true camera centres (the translation of
``T_map_cam``). Rotation error: arccos((trace(R_true^T R_est) - 1) / 2) in degrees, with the
true rotation projected onto SO(3) first. A query without an estimate counts as failed
(infinite error), never as skipped.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .pose import Pose
from .so3 import project_to_so3, rotation_angle_deg

#: (metres, degrees) thresholds reported by default; (0.05, 2.0) is the paper's.
RECALL_THRESHOLDS: tuple[tuple[float, float], ...] = (
    (0.01, 1.0), (0.02, 2.0), (0.05, 2.0), (0.05, 5.0), (0.25, 2.0), (0.5, 5.0), (5.0, 10.0),
)


def pose_errors(T_map_cam_est: Pose | None, T_map_cam_true: Pose) -> tuple[float, float]:
    """-> (translation error in metres, rotation error in degrees); (inf, inf) if no estimate."""
    if T_map_cam_est is None:
        return float("inf"), float("inf")
    dt = float(np.linalg.norm(T_map_cam_est.t - T_map_cam_true.t))
    dr = float(rotation_angle_deg(project_to_so3(T_map_cam_true.R), T_map_cam_est.R))
    return dt, dr


def recall_table(
    errors_t: Sequence[float],
    errors_r: Sequence[float],
    thresholds: Sequence[tuple[float, float]] = RECALL_THRESHOLDS,
) -> dict:
    """Medians and recall (fraction in [0, 1]) at each (metres, degrees) threshold."""
    et = np.asarray(errors_t, dtype=np.float64)
    er = np.asarray(errors_r, dtype=np.float64)
    if et.shape != er.shape or et.ndim != 1:
        raise ValueError("errors_t and errors_r must be 1-D arrays of equal length")
    n = len(et)
    out = {
        "n": n,
        "median_t_m": float(np.median(et)) if n else float("nan"),
        "median_r_deg": float(np.median(er)) if n else float("nan"),
        "recall": {},
    }
    for t, r in thresholds:
        key = f"{t * 100:g}cm_{r:g}deg"
        out["recall"][key] = float(np.mean((et <= t) & (er <= r))) if n else 0.0
    return out
