"""Signed rotation / translation errors of two rows of one eval, per query: how much of the error
is common to both estimators (so in the ground truth or the shared map, not in either solver)."""
import json, sys, numpy as np
from scipy.spatial.transform import Rotation as Rr
r = json.load(open(sys.argv[1])); a, b = sys.argv[2], sys.argv[3]
rows = {row['key'] + (('[' + row['label'].split('[')[-1]) if '[' in row['label'] else ''): row for row in r['rows']}
print(list(rows))
def errs(row):
    out = {}
    for q in row['queries']:
        if q['status'] != 'localized' or q.get('T_map_cam_est') is None: continue
        e, t = q['T_map_cam_est'], q['T_map_cam_true']
        q2r = lambda d: Rr.from_quat([d['q']['x'], d['q']['y'], d['q']['z'], d['q']['w']])
        Re, Rt = q2r(e), q2r(t)
        rot = (Rt.inv() * Re).as_rotvec(degrees=True)          # camera axes
        dt = Rt.inv().apply(np.array(e['t']) - np.array(t['t']))  # camera axes, m
        out[q['name']] = np.r_[rot, dt * 100]
    return out
A, B = errs(rows[a]), errs(rows[b])
both = sorted(set(A) & set(B))
X, Y = np.array([A[n] for n in both]), np.array([B[n] for n in both])
print(f"{len(both)} queries localized by both")
for k, ax in enumerate(['rot x (deg)', 'rot y', 'rot z', 't x (cm)', 't y', 't z']):
    c = np.corrcoef(X[:, k], Y[:, k])[0, 1]
    print(f"{ax:12s} corr {c:+.2f}  rms {a} {np.sqrt(np.mean(X[:,k]**2)):.3f}  {b} {np.sqrt(np.mean(Y[:,k]**2)):.3f}  rms of difference {np.sqrt(np.mean((X[:,k]-Y[:,k])**2)):.3f}")
ma, mb = np.linalg.norm(X[:, :3], axis=1), np.linalg.norm(Y[:, :3], axis=1)
md = np.linalg.norm(X[:, :3] - Y[:, :3], axis=1); mm = np.linalg.norm((X[:, :3] + Y[:, :3]) / 2, axis=1)
print(f"median |rot| {a} {np.median(ma):.3f}  {b} {np.median(mb):.3f}  |difference| {np.median(md):.3f}  |mean of the two| {np.median(mm):.3f}")
