"""tum-fr1-rpy: align against the slowest-turning of the K nearest references (their poses and
images suffer least from time offsets and blur)."""
import sys, logging, pickle
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from tum_time_offset import _Truth, _stamp
from cloudvision_vps.server.engine import Localizer, PreparedMap, retrieve, select
from cloudvision_vps.server.engine import pipeline as pl
logging.basicConfig(level=logging.WARNING)
K = int(sys.argv[1]); PICK = int(sys.argv[2])
TUM = cd.Path('/work/shared/data/tum-fr1-rpy')
prepared = PreparedMap.load('/tmp/h6/prep-tum')
truth = _Truth(TUM / 'groundtruth.txt')
def speed(name):
    ts = min(max(_stamp(name), truth.stamps[0] + 0.01), truth.stamps[-1] - 0.01)
    return float(np.linalg.norm((truth.rotation(ts - 0.01).inv() * truth.rotation(ts + 0.01)).as_rotvec()) / 0.02)
omega = np.array([speed(n) for n in prepared.names])
def _select(self, q, T_cam_map):
    st, prep = q.st, q.prepared
    near = retrieve.references_near_prior(prep.camera_centres, T_cam_map.inverse(), K, pl.PRIOR_RADIUS_M, pl.PRIOR_ANGLE_DEG)
    near = [int(i) for i in near]
    if K != PICK:
        near = sorted(near, key=lambda i: omega[i])[:PICK]
    refs = near if len(near) else q.refs[:PICK]
    sel = select.gather(prep, refs)
    sel = select.select_for_query(sel, q.camera, T_cam_map, st.alignment.max_points, np.random.default_rng(pl.SEED))
    return sel, self._levels(sel, q.dense, prep), refs
pl.Localizer._select = _select
loc = Localizer.from_config({"num_threads": 1})
qs = cd.read_queries(str(TUM), 'tum', set(prepared.names), None)
rows = []
for q in qs.queries:
    r = loc.localize(prepared, q.load_rgb(), q.camera)
    e = None if r.T_map_cam is None else [float(x) for x in r.T_map_cam.distance(q.T_map_cam)]
    rows.append((q.name, e))
pickle.dump(rows, open(f'/tmp/s11/slow-{K}-{PICK}.pkl', 'wb'))
e = np.array([x[1] if x[1] else (np.inf, np.inf) for x in rows]); loc_ = np.isfinite(e[:, 0])
print(K, PICK, 'loc', loc_.sum(), 'ok', np.sum((e[:, 0] < .05) & (e[:, 1] < 2)), f"median {100*np.median(e[loc_,0]):.2f} cm {np.median(e[loc_,1]):.3f} deg", 'db speed median deg/s', np.degrees(np.median(omega)))
