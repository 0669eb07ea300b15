"""A copy of tum-fr1-rpy (symlinks) whose groundtruth.txt holds the mocap pose read TAU ms
before each colour stamp (slerp/linear between the file's own samples; clamped at the ends).
queries_gt.txt unchanged (the eval's score); rescoring at -TAU gives the self-consistent score."""
import sys, os
from pathlib import Path
import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from tum_time_offset import _Truth
src = Path("/work/shared/data/tum-fr1-rpy"); tau = float(sys.argv[1]) / 1000
dst = Path(f"/tmp/s13/tumshift/m{sys.argv[1]}"); dst.mkdir(parents=True, exist_ok=True)
for p in src.iterdir():
    if p.name != "groundtruth.txt" and not (dst / p.name).exists():
        os.symlink(p, dst / p.name)
tr = _Truth(src / "groundtruth.txt")
t = tr.stamps
ts = np.clip(t - tau, t[0], t[-1])
lines = [l for l in open(src / "groundtruth.txt") if l.startswith("#")]

with open(dst / "groundtruth.txt", "w") as f:
    f.writelines(lines)
    for ti, si in zip(t, ts):
        q = tr.rotation(si).as_quat(); p = tr.position(si)
        f.write(f"{ti:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {q[0]:.7f} {q[1]:.7f} {q[2]:.7f} {q[3]:.7f}\n")
