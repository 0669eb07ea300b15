"""Re-score an eval's estimates after T_map_cam_est @ Delta^-1 (the map's extrinsic correction)."""
import json, sys, numpy as np
from scipy.spatial.transform import Rotation as R
res = json.load(open(sys.argv[1])); D = np.load(sys.argv[2]); Dinv = np.linalg.inv(D)
def T(p):
    M = np.eye(4); M[:3, :3] = R.from_quat([p['q'][k] for k in 'xyzw']).as_matrix(); M[:3, 3] = p['t']; return M
for row in res['rows']:
    et, er = [], []
    for q in row['queries']:
        if q['status'] != 'localized': et.append(np.inf); er.append(np.inf); continue
        E = T(q['T_map_cam_est']) @ Dinv; G = T(q['T_map_cam_true'])
        et.append(np.linalg.norm(E[:3, 3] - G[:3, 3]))
        er.append(np.degrees(R.from_matrix(E[:3, :3] @ G[:3, :3].T).magnitude()))
    et, er = np.array(et), np.array(er); n = len(et)
    print(f"{row['label']}: median {100*np.median(et):.2f} cm / {np.median(er):.3f} deg, (2 cm, 2 deg) {100*np.mean((et<.02)&(er<2)):.1f} %, "
          f"(5 cm, 2 deg) {100*np.mean((et<.05)&(er<2)):.1f} %, (5 cm, 5 deg) {100*np.mean((et<.05)&(er<5)):.1f} %, localized {int(np.isfinite(et).sum())}/{n}, "
          f"wrong {int(np.sum(np.isfinite(et)&((et>.25)|(er>5))))}")
