"""bench/tum_time_offset.py: estimates read a known time off a synthetic trajectory are
re-scored to the truth at that offset, and the rate fit finds the offset along the angular
velocity."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import tum_time_offset  # noqa: E402


def _case(tmp_path, tau_s=-0.008):
    t = 1000.0 + np.arange(0, 4, 1 / 30)
    rot = Rotation.from_rotvec(np.column_stack([0.6 * np.sin(2 * t), 0.8 * np.cos(1.3 * t),
                                                0.4 * np.sin(0.7 * t)]))
    pos = np.column_stack([np.sin(t), np.cos(t), 0.1 * t])
    gt = tmp_path / "groundtruth.txt"
    np.savetxt(gt, np.column_stack([t, pos, rot.as_quat()]), fmt="%.9f")
    slerp = Slerp(t, rot)
    queries = []
    for k in range(10, len(t) - 10, 5):  # the estimate: the truth read tau later
        q = slerp([t[k] + tau_s])[0].as_quat()
        queries.append({"name": f"{t[k]:.6f}", "status": "localized",
                        "T_map_cam_est": {"t": pos[k].tolist(), "q": dict(zip("xyzw", q))}})
    queries.append({"name": f"{t[5]:.6f}", "status": "not_localized", "T_map_cam_est": None})
    return {"rows": [{"label": "ours", "queries": queries}]}, gt


def test_rescore_at_the_estimates_offset_removes_the_rotation_error(tmp_path):
    results, gt = _case(tmp_path)
    rows = {r["offset_ms"]: r for r in tum_time_offset.rescore(results, gt, [0.0, -8.0])}
    assert rows[0.0]["median_r_deg"] > 0.3
    assert rows[-8.0]["median_r_deg"] < 0.02


def test_rate_fit_finds_the_offset_along_the_angular_velocity(tmp_path):
    results, gt = _case(tmp_path)
    fits = {f["rotation_error"].split(" (")[0]: f for f in tum_time_offset.rate_fit(results, gt)}
    assert fits["minus tau w"]["tau_ms"] == pytest.approx(-8.0, abs=0.5)
    assert fits["minus tau w"]["median_r_deg"] < 0.1 * fits["as estimated"]["median_r_deg"]
    assert fits["minus A w"]["A_diag_ms"] == pytest.approx([-8.0] * 3, abs=1.0)
    n = len(results["rows"][0]["queries"])  # the failure stays one
    assert fits["minus A w"]["within_5cm_2deg"] == pytest.approx((n - 1) / n)


def test_floor_is_the_score_of_the_truth_read_off_the_stamps(tmp_path):
    results, gt = _case(tmp_path)
    localized = [q for q in results["rows"][0]["queries"] if q["status"] == "localized"]
    queries_gt = tmp_path / "queries_gt.txt"
    queries_gt.write_text("# name tx ty tz qx qy qz qw\n" + "".join(f"{q['name']}.jpg 0 0 0 0 0 0 1\n" for q in localized))
    rows = {r["offset_ms"]: r for r in tum_time_offset.floor(gt, queries_gt, [0.0, -8.0])}
    assert rows[0.0]["median_r_deg"] == 0.0 and rows[0.0]["within_5cm_2deg"] == 1.0
    # the estimates of _case are the truth read 8 ms early: the floor at -8 ms is their score
    scored = tum_time_offset.rescore({"rows": [{"label": "ours", "queries": localized}]}, gt, [0.0])[0]
    assert rows[-8.0]["queries"] == len(localized)
    assert rows[-8.0]["median_r_deg"] == pytest.approx(scored["median_r_deg"], rel=1e-6)
