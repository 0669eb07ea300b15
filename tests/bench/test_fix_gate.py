"""bench/fix_gate.py replay: a recorded sequence with an alias, replayed with simulated odometry."""
from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import fix_gate  # noqa: E402

from cloudvision_vps.geometry import Pose  # noqa: E402


def test_replay_counts_what_the_gate_passes(tmp_path, capsys):
    truth = [Pose.exp(np.array([0.2 * k, 0, 0, 0, 0, 0.02 * k])) for k in range(15)]
    shift = Pose.exp(np.array([1.0, 0, 0, 0, 0, 0]))
    cov = np.diag([1e-4] * 3 + [1e-5] * 3)
    rows = [{"name": f"{k:06d}", "status": "localized" if k != 3 else "not_localized",
             "confidence": 1.0, "T": (shift @ T if k in (8, 9) else T).matrix(), "cov": cov,
             "T_true": T.matrix()} for k, T in enumerate(truth)]
    rec = tmp_path / "fixes.pkl"
    rec.write_bytes(pickle.dumps({"set": "corridor", "options": {}, "rows": rows}))
    out = tmp_path / "gate.json"
    assert fix_gate.main(["replay", str(rec), "--seeds", "2", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [d["odometry"] for d in doc] == list(fix_gate.DRIFTS)
    for d in doc:
        assert d["localized"]["mean"] == 14 and d["wrong"]["mean"] == 2
        assert d["wrong_passed"]["max"] == 0 and d["right_passed"]["mean"] == 11  # first one held
    assert "| corridor |" in capsys.readouterr().out
