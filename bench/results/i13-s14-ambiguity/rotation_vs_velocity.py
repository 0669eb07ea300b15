"""How much of tum-fr1-rpy's rotation error follows the ground truth's angular velocity (the
clock between mocap and camera, rolling shutter): fitted on the queries themselves, so an upper
bound of what a clock or rolling-shutter model could remove, not a correction to apply.

    python rotation_vs_velocity.py dumps/tum-ar3.pkl      (a bench/calibrate_dump.py --format tum dump)
"""
import pickle, sys
import numpy as np

rows = [r for r in pickle.load(open(sys.argv[1], "rb")) if "dr" in r and r["localized"]]
dr = np.array([r["dr"] for r in rows])                 # rotation error, map frame (rad)
w = np.array([r["gt_twist"][3:] for r in rows])        # ground truth angular velocity, map frame (rad/s)
deg = np.degrees
print(f"{len(rows)} localized: median rotation error {deg(np.median(np.linalg.norm(dr, axis=1))):.3f} deg, "
      f"median angular speed {deg(np.median(np.linalg.norm(w, axis=1))):.1f} deg/s")
tau = np.sum(dr * w) / np.sum(w * w)                   # one clock offset: dr = tau w
print(f"one clock offset: tau {1000 * tau:.1f} ms, median after {deg(np.median(np.linalg.norm(dr - tau * w, axis=1))):.3f} deg")
Rt = [r["T_true"][:3, :3] for r in rows]               # camera axes: dr_cam = A w_cam + bias
drc = np.array([R.T @ d for R, d in zip(Rt, dr)])
X = np.c_[np.array([R.T @ x for R, x in zip(Rt, w)]), np.ones(len(rows))]
A, *_ = np.linalg.lstsq(X, drc, rcond=None)
print(f"camera axes, linear in w + bias: median after {deg(np.median(np.linalg.norm(drc - X @ A, axis=1))):.3f} deg; "
      f"diag(A) {np.round(1000 * np.diag(A[:3]), 1).tolist()} ms, bias {np.round(deg(A[3]), 3).tolist()} deg")
