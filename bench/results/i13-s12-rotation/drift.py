"""Rotation drift from the truth (gtstart.py output) regressed on the ground truth's turn rate per camera axis (session record)."""
import pickle, sys, numpy as np
sys.path.insert(0, '/work/main/bench')
import calibrate_dump as cd
from scipy.spatial.transform import Rotation as Rr
from scipy.stats import spearmanr
rows = pickle.load(open(sys.argv[1], 'rb'))
tw = cd.tum_twists('/work/shared/data/tum-fr1-rpy')
for tag in ('fine', 'all', 'finest'):
    D, W = [], []
    for r in rows:
        Rg = r['T_gt'][:3, :3]; Re = r[tag + '_T'][:3, :3]
        D.append(Rr.from_matrix(Rg.T @ Re).as_rotvec(degrees=True))
        W.append(np.degrees(Rg.T @ tw(cd.stamp(r['name']))[3:]))
    D, W = np.array(D), np.array(W)
    s = []
    for k, ax in enumerate('xyz'):
        tau = np.sum(D[:, k] * W[:, k]) / np.sum(W[:, k] ** 2)
        res = D[:, k] - tau * W[:, k]
        s.append(f"{ax}: tau {tau*1e3:+.1f} ms (rho {spearmanr(D[:,k], W[:,k])[0]:+.2f}) rms {np.sqrt(np.mean(D[:,k]**2)):.2f} -> {np.sqrt(np.mean(res**2)):.2f} deg")
    print(tag, '; '.join(s))
