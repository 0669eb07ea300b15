"""Session record: the from-the-truth move of bench/tum_from_truth.py outputs (2 finest levels) by the turn rate."""
import json, sys, numpy as np
sys.path.insert(0, '/work/main/bench')
from pathlib import Path
from tum_time_offset import _Truth, _stamp
truth = _Truth(Path('/work/shared/data/tum-fr1-rpy/groundtruth.txt'))
def rates_moves(path):
    row = json.load(open(path))['rows'][0]
    out = []
    for q in row['queries']:
        ts = min(max(_stamp(q['name']), truth.stamps[0] + 0.01), truth.stamps[-1] - 0.01)
        w = (truth.rotation(ts - 0.01).inv() * truth.rotation(ts + 0.01)).as_rotvec() / 0.02
        out.append((np.degrees(np.linalg.norm(w)), q['error_r_deg'], q['error_t_m']))
    return np.array(out)
for name, path in zip(sys.argv[1::2], sys.argv[2::2]):
    X = rates_moves(path)
    for lo, hi in ((0, 40), (40, 60), (60, 90), (90, 400)):
        m = (X[:, 0] >= lo) & (X[:, 0] < hi)
        if m.sum():
            print(f"{name:20s} rate {lo:3d}-{hi:3d} deg/s: n {m.sum():3d} median move {np.median(X[m, 1]):.3f} deg, "
                  f"within (5 cm, 2 deg) {np.mean((X[m, 1] < 2) & (X[m, 2] < .05)) * 100:.0f} %")
