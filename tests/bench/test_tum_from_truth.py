"""bench/tum_from_truth.py: its summary of the LM's moves from the truth, and its results.json,
which bench/tum_time_offset.py reads back: a move that follows the turn rate by a time is found."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cloudvision_vps.geometry import Pose

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import tum_from_truth  # noqa: E402
import tum_time_offset  # noqa: E402

RATE = np.radians(80.0)   # rad/s about the camera's x axis (pitch)


def _matrix(t: float) -> np.ndarray:
    """T_map_cam of a camera pitching at RATE and moving 0.1 m/s along the map's x."""
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec([RATE * t, 0.0, 0.0]).as_matrix()
    M[:3, 3] = [0.1 * t, 0.0, 1.0]
    return M


def _truths(rows) -> dict:
    return {r["name"]: Pose.from_matrix(_matrix(float(r["name"]))) for r in rows}


def _rows(stamps, tau_s: float) -> list[dict]:
    """Every variant's pose = the truth tau_s later (and 2 cm off for the finest level)."""
    rows = []
    for ts in stamps:
        row = {"name": f"{ts:.6f}", "support_at_truth": 0.1}
        for k, label in enumerate(tum_from_truth.VARIANTS):
            M = _matrix(ts + tau_s)
            M[:3, 3] += [0.0, 0.02 * (k == 2), 0.0]
            row[label] = {"T_map_cam": Pose.from_matrix(M), "support": 0.2 + 0.1 * k}
        rows.append(row)
    return rows


def test_summary_measures_the_move_from_the_truth():
    stamps = np.linspace(10.0, 11.0, 21)
    rows = _rows(stamps, -0.02)
    fits = tum_from_truth.summary(rows, _truths(rows))
    assert [f["variant"] for f in fits] == list(tum_from_truth.VARIANTS)
    for k, f in enumerate(fits):
        assert f["queries"] == 21
        assert f["median_move_deg"] == pytest.approx(80.0 * 0.02, rel=1e-6)   # 1.6 deg
        assert f["within_5cm_2deg"] == 1.0
        assert f["support_at_truth"] == pytest.approx(0.1)
        assert f["support_after"] == pytest.approx(0.2 + 0.1 * k)
    assert fits[2]["median_move_cm"] == pytest.approx(100 * np.hypot(0.002, 0.02), rel=1e-6)


def test_results_json_feeds_the_rate_fit(tmp_path):
    stamps = np.arange(10.0, 12.0, 1 / 30)
    gt = tmp_path / "groundtruth.txt"
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ts in np.arange(9.0, 13.0, 1 / 30):
        M = _matrix(ts)
        q = Rotation.from_matrix(M[:3, :3]).as_quat()
        lines.append(f"{ts:.6f} " + " ".join(f"{v:.9f}" for v in (*M[:3, 3], *q)))
    gt.write_text("\n".join(lines) + "\n")
    rows = _rows(stamps[5:-5], -0.015)
    results = tum_from_truth.as_results(rows, _truths(rows))
    assert len(results["rows"]) == len(tum_from_truth.VARIANTS)
    assert results["rows"][0]["queries"][0]["error_r_deg"] == pytest.approx(80.0 * 0.015, rel=1e-4)
    fits = tum_time_offset.rate_fit(results, gt)
    estimated = [f for f in fits if f["rotation_error"] == "as estimated"]
    assert len(estimated) == 3
    for f in estimated:
        assert f["tau_ms"] == pytest.approx(-15.0, abs=0.5)
        assert f["A_diag_ms"][0] == pytest.approx(-15.0, abs=0.5)
        assert f["median_r_deg"] == pytest.approx(80.0 * 0.015, rel=0.02)
