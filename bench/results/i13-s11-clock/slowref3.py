"""references ranked by distance + 2 cm/deg x (viewing angle + turn rate x TAU): the nearest-2 rule
with the pose error a turn rate implies at TAU; rate from the trajectory at the db stamps."""
import sys, logging, pickle
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from tum_time_offset import _Truth, _stamp
from cloudvision_vps.server.engine import Localizer, PreparedMap, retrieve, select
from cloudvision_vps.server.engine import pipeline as pl
logging.basicConfig(level=logging.WARNING)
TAU = float(sys.argv[1]); PICK = int(sys.argv[2])
TUM = cd.Path('/work/shared/data/tum-fr1-rpy')
prepared = PreparedMap.load('/tmp/h6/prep-tum')
truth = _Truth(TUM / 'groundtruth.txt')
def speed(name):
    ts = min(max(_stamp(name), truth.stamps[0] + 0.01), truth.stamps[-1] - 0.01)
    return float(np.degrees(np.linalg.norm((truth.rotation(ts - 0.01).inv() * truth.rotation(ts + 0.01)).as_rotvec()) / 0.02))
rate = np.array([speed(n) for n in prepared.names])
def _select(self, q, T_cam_map):
    st, pm = q.st, q.prepared
    T = T_cam_map.inverse(); db = pm.camera_centres
    dist = np.linalg.norm(db.centres - T.t, axis=1)
    ang = np.degrees(np.arccos(np.clip(db.axes @ T.R[:, 2], -1.0, 1.0)))
    ok = (dist <= pl.PRIOR_RADIUS_M) & (ang <= pl.PRIOR_ANGLE_DEG)
    score = dist + 0.02 * (ang + rate * TAU)
    ids = np.flatnonzero(ok)
    refs = [int(i) for i in ids[np.argsort(score[ids], kind="stable")][:PICK]] or q.refs[:PICK]
    sel = select.gather(pm, refs)
    sel = select.select_for_query(sel, q.camera, T_cam_map, st.alignment.max_points, np.random.default_rng(pl.SEED))
    return sel, self._levels(sel, q.dense, pm), refs
pl.Localizer._select = _select
loc = Localizer.from_config({"num_threads": 1})
qs = cd.read_queries(str(TUM), 'tum', set(prepared.names), None)
rows = []
for q in qs.queries:
    r = loc.localize(prepared, q.load_rgb(), q.camera)
    rows.append((q.name, None if r.T_map_cam is None else [float(x) for x in r.T_map_cam.distance(q.T_map_cam)]))
e = np.array([x[1] if x[1] else (np.inf, np.inf) for x in rows]); ok_ = np.isfinite(e[:, 0])
print('tau', TAU, 'pick', PICK, 'loc', ok_.sum(), 'ok', np.sum((e[:, 0] < .05) & (e[:, 1] < 2)), f"median {100*np.median(e[ok_,0]):.2f} cm {np.median(e[ok_,1]):.3f} deg")
