"""bench/tum_row_split.py: the line time is recovered from half-image rotations that a rolling
shutter of a known line time makes, and is ~0 without one."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import tum_row_split  # noqa: E402


def _rows(line_time_s: float, noise_rad: float, n: int = 200, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        omega = rng.normal(0, 1.5, 3)                      # rad/s, camera frame
        gap = rng.uniform(150, 250)                        # rows between the halves' means
        rot = -gap * line_time_s * omega + rng.normal(0, noise_rad, 3)
        rows.append({"omega": omega.tolist(), "keypoints": {"rotation": rot.tolist(), "row_gap": gap}})
    return rows


def test_line_time_is_recovered_per_axis():
    fit = tum_row_split.line_times(_rows(25e-6, 0.002), "keypoints")
    assert fit["queries"] == 200
    for axis in ("x (pitch)", "y (yaw)", "z (roll)"):
        assert fit[axis]["us_per_row"] == pytest.approx(25.0, abs=3 * fit[axis]["se_us_per_row"] + 0.5)
        assert fit[axis]["spearman"] > 0.8


def test_no_rolling_shutter_gives_no_line_time():
    fit = tum_row_split.line_times(_rows(0.0, 0.002), "keypoints")
    for axis in ("x (pitch)", "y (yaw)", "z (roll)"):
        assert abs(fit[axis]["us_per_row"]) < 4 * fit[axis]["se_us_per_row"]
        assert abs(fit[axis]["spearman"]) < 0.3
