"""Per query: the optimum of each feature level alone (LM from the engine's pose) -> rate fit."""
import sys, json, logging, pickle
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from tum_time_offset import _Truth, _stamp
from scipy.spatial.transform import Rotation
from cloudvision_vps.server.engine import Localizer, PreparedMap, lm, retrieve, select
from cloudvision_vps.server.engine import pipeline as pl
logging.basicConfig(level=logging.WARNING)
TUM = cd.Path('/work/shared/data/tum-fr1-rpy')
loc = Localizer.from_config({"num_threads": 1})
prepared = PreparedMap.load(sys.argv[1])
qs = cd.read_queries(str(TUM), 'tum', set(prepared.names), None)
truth = _Truth(TUM / 'groundtruth.txt')
st = loc.stages
rows = []
for q in qs.queries:
    img, cam = q.load_rgb(), q.camera
    r = loc.localize(prepared, img, cam)
    if r.T_map_cam is None:
        continue
    T = r.T_map_cam.inverse()
    near = retrieve.references_near_prior(prepared.camera_centres, r.T_map_cam, pl.ALIGN_REFERENCES, pl.PRIOR_RADIUS_M, pl.PRIOR_ANGLE_DEG)
    sel = select.select_for_query(select.gather(prepared, [int(i) for i in near]), cam, T, 1024, np.random.default_rng(0))
    levels = loc._levels(sel, loc.dense(img, cam), prepared)
    ts = min(max(_stamp(q.name), truth.stamps[0] + 0.01), truth.stamps[-1] - 0.01)
    Rt = truth.rotation(ts)
    out = {'name': q.name, 'w': (truth.rotation(ts - 0.01).inv() * truth.rotation(ts + 0.01)).as_rotvec() / 0.02, 't_true': truth.position(ts)}
    for key, lv in (('engine', None), ('fine', levels[-1:]), ('mid', levels[-2:-1]), ('coarse', levels[:1])):
        Tk = T if lv is None else lm.align(sel.xyz, lv, T, st.lm_options).T_cam_map
        Rw = Rotation.from_matrix(Tk.inverse().matrix()[:3, :3])
        out[key] = ((Rt.inv() * Rw).as_rotvec(), float(np.linalg.norm(Tk.inverse().matrix()[:3, 3] - out['t_true'])))
    rows.append(out)
pickle.dump(rows, open(sys.argv[2], 'wb'))
W = np.array([x['w'] for x in rows])
for key in ('engine', 'fine', 'mid', 'coarse'):
    E = np.array([x[key][0] for x in rows]); t = np.array([x[key][1] for x in rows])
    A = np.linalg.lstsq(W, E, rcond=None)[0]
    tau = (E * W).sum() / (W * W).sum()
    r = np.degrees(np.linalg.norm(E, axis=1))
    print(f"{key:7s} n {len(E)} median R {np.median(r):.3f} t {100*np.median(t):.2f} cm ok {np.sum((t<.05)&(r<2))} tau {1e3*tau:.1f} ms diag {np.round(1e3*np.diag(A),1)} ms; after A: {np.degrees(np.median(np.linalg.norm(E - W@A,axis=1))):.3f}")
