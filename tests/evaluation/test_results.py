"""Table I summary, Markdown, JSON and plot on hand-made results."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cloudvision_vps.evaluation.results import (
    QueryRecord, RowResult, confidence_of, markdown_table, recall_at_precision, retrieval_correct,
    summarise, trust, trust_table, write_outputs,
)
from cloudvision_vps.geometry import Pose, so3_exp


def _rec(name, dt_m, dr_deg, latency=10.0, correct=True):
    truth = Pose(so3_exp([0.1, 0.2, 0.3]), [1.0, 2.0, 3.0])
    if dt_m is None:
        return QueryRecord(name, truth, None, latency, "db0" if correct is not None else None, correct)
    est = Pose(truth.R @ so3_exp([0.0, 0.0, np.radians(dr_deg)]), truth.t + [dt_m, 0.0, 0.0])
    return QueryRecord(name, truth, est, latency, "db0", correct)


def test_summary_counts_failures_as_infinite():
    recs = [_rec("a", 0.01, 1.0, 5.0), _rec("b", 0.03, 3.0, 7.0), _rec("c", 0.10, 0.5, 9.0),
            _rec("d", None, None, 11.0, correct=False)]
    s = summarise(recs, map_points=2_500_000)
    assert s["n"] == 4 and s["failed"] == 1
    # median over 4 values with one inf: (0.03 + 0.10) / 2
    assert s["median_t_cm"] == pytest.approx(6.5)
    assert s["median_r_deg"] == pytest.approx(2.0)
    assert s["recall"]["5cm_2deg"] == pytest.approx(0.25)  # only "a"
    assert s["recall"]["5cm_5deg"] == pytest.approx(0.5)   # "a", "b"
    assert s["map_points_M"] == pytest.approx(2.5)
    assert s["retrieval_recall1"] == pytest.approx(0.75)
    assert s["p50_latency_ms"] == pytest.approx(8.0)


def test_all_failed_median_is_inf_and_no_retrieval_is_none():
    recs = [_rec(str(i), None, None, correct=None) for i in range(3)]
    s = summarise(recs)
    assert math.isinf(s["median_t_cm"]) and s["recall"]["5cm_5deg"] == 0.0
    assert s["retrieval_recall1"] is None and s["map_points_M"] is None


def test_retrieval_correct_thresholds():
    q = Pose.identity()
    assert retrieval_correct(Pose(np.eye(3), [1.9, 0, 0]), q)
    assert not retrieval_correct(Pose(np.eye(3), [2.1, 0, 0]), q)
    assert not retrieval_correct(Pose(so3_exp([0, 0, np.radians(31)]), [0, 0, 0]), q)


def test_markdown_json_and_plot(tmp_path):
    rows = [RowResult("ours", "ours (LiDAR map)", [_rec("a", 0.004, 0.05), _rec("b", 0.006, 0.08)], 720_000),
            RowResult("retrieval", "retrieval only", [_rec("a", 0.5, 10.0), _rec("b", None, None, correct=False)])]
    md = markdown_table(rows)
    lines = md.splitlines()
    assert len(lines) == 4 and lines[0].startswith("| Method")
    assert "| ours (LiDAR map) | 0.50 | 0.065 | 100.0 | 100.0 | 0.720 | 100.0 |" in lines[2]
    assert "| retrieval only | inf |" in lines[3] and lines[3].endswith("| 1/2 |")
    tiny = RowResult("sfm", "sfm", [_rec("a", 0.01, 0.1)], 148)
    assert "| 0.000148 |" in markdown_table([tiny])
    paths = write_outputs(rows, tmp_path, {"world": "x"})
    data = json.loads(paths["json"].read_text())  # strict JSON: no NaN / Infinity
    assert data["rows"][1]["queries"][1]["status"] == "failed"
    assert data["rows"][1]["queries"][1]["error_t_m"] is None
    assert data["rows"][0]["queries"][0]["error_t_m"] == pytest.approx(0.004)
    assert paths["plot"].stat().st_size > 1000 and paths["table"].read_text().startswith(md + "\n\n")
    assert "| ours (LiDAR map) | 0.50 | 0.065 |" in paths["table"].read_text().split("\n\n")[1]


def _conf(rec, c):
    rec.info["confidence"] = c
    return rec


def test_trust_wrong_but_localized_and_pr_curve():
    recs = [_conf(_rec("a", 0.01, 0.5), 0.9), _conf(_rec("b", 0.30, 0.5), 0.8),   # b: 30 cm off
            _conf(_rec("c", 0.02, 6.0), 0.4), _conf(_rec("d", 0.02, 1.0), 0.3),   # c: 6 deg off
            _rec("e", None, None)]
    negs = [QueryRecord("n1", None, Pose.identity(), 1.0, info={"confidence": 0.35}),
            QueryRecord("n2", None, None, 1.0)]
    t = trust(recs, negs)
    assert t["localized"] == 4 and t["wrong_localized"] == 2 and t["wrong_localized_rate"] == 0.5
    assert t["wrong_names"] == ["b", "c"] and t["confidence"] == "confidence"
    assert t["negatives"] == {"n": 2, "localized": 1, "localized_rate": 0.5}
    curve = {round(p["threshold"], 2): p for p in t["pr_curve"]}
    assert [round(p["threshold"], 2) for p in t["pr_curve"]] == [0.9, 0.8, 0.4, 0.3]
    assert curve[0.9]["precision"] == 1.0 and curve[0.9]["recall"] == pytest.approx(0.2)
    assert curve[0.8]["precision"] == 0.5 and curve[0.3]["precision"] == 0.5
    assert curve[0.3]["recall"] == pytest.approx(0.4) and curve[0.3]["negatives_accepted"] == 1
    assert curve[0.4]["negatives_accepted"] == 0
    assert t["recall_at_precision"]["1"] == {"recall": pytest.approx(0.2), "threshold": 0.9}
    assert recall_at_precision([{"precision": 0.5, "recall": 0.9, "threshold": 1.0,
                                 "negatives_accepted": 0}], 0.99) == (0.0, None)
    # SIFT rows: the inlier count is the confidence; a row without any has none
    s = _rec("s", 0.01, 0.1)
    s.info["num_inliers"] = 40
    assert confidence_of(s) == (40.0, "num_inliers") and confidence_of(_rec("x", 0.01, 0.1))[1] == "none"


def test_negatives_in_outputs(tmp_path):
    negs = [QueryRecord("n1", None, Pose.identity(), 1.0, info={"confidence": 0.2})]
    rows = [RowResult("ours", "ours (LiDAR map)", [_conf(_rec("a", 0.004, 0.05), 0.9)], 10, negatives=negs)]
    paths = write_outputs(rows, tmp_path)
    data = json.loads(paths["json"].read_text())
    assert data["rows"][0]["negatives"][0]["status"] == "localized"
    assert data["rows"][0]["summary"]["trust"]["negatives"]["localized"] == 1
    table = paths["table"].read_text()
    assert "| ours (LiDAR map) | confidence | 0/1 (0.0 %) | 1/1 |" in table
    # the negative (0.2) is below 0.9: every query is accepted and right at 0.9
    assert "| 100.0 % (0.9) |" in table and "| 100.0 % (0.9) |" in trust_table(rows)
