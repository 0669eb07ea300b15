"""Align against the slowest-turning of the K nearest references, the turn rate from the
database images' own poses and time stamps (central difference over time-sorted neighbours)."""
import sys, json, logging, pickle
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from scipy.spatial.transform import Rotation
from cloudvision_vps.server.engine import Localizer, PreparedMap, retrieve, select
from cloudvision_vps.server.engine import pipeline as pl
logging.basicConfig(level=logging.WARNING)
SETS = {'tum': ('/work/shared/data/tum-fr1-rpy', 'tum', '/tmp/h6/prep-tum', '/tmp/s11/tum-default/maps/tum-full_opencv-f2e73b0e/lidar'),
        'small': ('/tmp/h6/small/robot', 'robot', '/tmp/h6/prep-small', '/tmp/h6/small-map'),
        'office': ('/tmp/h6/office/robot', 'robot', '/tmp/h6/prep-office', '/tmp/h6/office-map'),
        '7s': ('/work/shared/data/7scenes-redkitchen-50', '7scenes', '/tmp/h6/prep-7s', None)}
setname, K, PICK = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
qpath, fmt, prep, mapdir = SETS[setname]
prepared = PreparedMap.load(prep)
rate = np.full(len(prepared.names), np.nan)
if mapdir:
    ims = json.load(open(mapdir + '/images.json'))['images']
    by = {im['name']: im for im in ims}
    ts = np.array([by[n]['timestamp'] if by[n].get('timestamp') is not None else np.nan for n in prepared.names])
    R = [Rotation.from_quat([by[n]['T_map_cam']['rotation'][k] for k in 'xyzw']) for n in prepared.names]
    order = np.argsort(ts)
    for a, i, b in zip(order[:-2], order[1:-1], order[2:]):
        if np.isfinite(ts[a]) and np.isfinite(ts[b]) and ts[b] - ts[a] < 1.0:
            rate[i] = (R[a].inv() * R[b]).magnitude() / (ts[b] - ts[a])
    for end, nb in ((order[0], order[1]), (order[-1], order[-2])):
        if np.isfinite(ts[end]) and np.isfinite(ts[nb]) and abs(ts[nb] - ts[end]) < 0.5:
            rate[end] = (R[end].inv() * R[nb]).magnitude() / abs(ts[nb] - ts[end])
def _select(self, q, T_cam_map):
    st, pm = q.st, q.prepared
    near = [int(i) for i in retrieve.references_near_prior(pm.camera_centres, T_cam_map.inverse(), K, pl.PRIOR_RADIUS_M, pl.PRIOR_ANGLE_DEG)]
    if near and np.all(np.isfinite(rate[near])):
        near = sorted(near, key=lambda i: rate[i])[:PICK]
    else:
        near = near[:pl.ALIGN_REFERENCES]
    refs = near if near else q.refs[:pl.ALIGN_REFERENCES]
    sel = select.gather(pm, refs)
    sel = select.select_for_query(sel, q.camera, T_cam_map, st.alignment.max_points, np.random.default_rng(pl.SEED))
    return sel, self._levels(sel, q.dense, pm), refs
if K > 0:
    pl.Localizer._select = _select
loc = Localizer.from_config({"num_threads": 1})
qs = cd.read_queries(qpath, fmt, set(prepared.names), None)
rows = []
for q in qs.queries:
    r = loc.localize(prepared, q.load_rgb(), q.camera)
    rows.append((q.name, None if r.T_map_cam is None else [float(x) for x in r.T_map_cam.distance(q.T_map_cam)]))
pickle.dump(rows, open(f'/tmp/s11/slow2-{setname}-{K}-{PICK}.pkl', 'wb'))
e = np.array([x[1] if x[1] else (np.inf, np.inf) for x in rows]); ok_ = np.isfinite(e[:, 0])
print(setname, K, PICK, 'n', len(e), 'loc', ok_.sum(), 'ok', np.sum((e[:, 0] < .05) & (e[:, 1] < 2)),
      f"median {100*np.median(e[ok_,0]):.3f} cm {np.median(e[ok_,1]):.3f} deg; rate known {np.isfinite(rate).mean():.2f}, median {np.degrees(np.nanmedian(rate)) if np.isfinite(rate).any() else float('nan'):.1f} deg/s")
