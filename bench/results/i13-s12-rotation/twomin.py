"""Session record (python twomin.py PREPARED OUT.pkl). Per TUM query: the finest-level support and LM cost at (a) the engine's pose, (b) the finest-level
minimum reached from the ground truth, both on the same points (selected at the ground truth)."""
import sys, logging, pickle
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from cloudvision_vps.server.engine import Localizer, PreparedMap, pipeline, lm
from cloudvision_vps.server.engine.init import QueryMatches
from cloudvision_vps.server.engine.verify import support_fraction
logging.basicConfig(level=logging.WARNING)
loc = Localizer.from_config({"num_threads": 1})
prepared = PreparedMap.load(sys.argv[1])
qs = cd.read_queries('/work/shared/data/tum-fr1-rpy', 'tum', set(prepared.names), None)
st = loc.stages
rows = []
for q in qs.queries:
    img = q.load_rgb()
    r = loc.localize(prepared, img, q.camera)
    if r.T_map_cam is None: continue
    timer = pipeline._Timer.start()
    qm = QueryMatches(st.initializer, img, prepared.keypoints)
    refs, _ = loc._references(prepared, img, None, st); qm.expect(refs)
    dense = loc.dense(img, q.camera)
    Q = pipeline._Query(prepared, q.camera, dense, qm, refs, st, timer)
    T0 = q.T_map_cam.inverse()
    out = {}
    for tag, Tsel in [('sel_gt', T0), ('sel_eng', r.T_map_cam.inverse())]:
        sel, levels, rr = loc._select(Q, Tsel)
        fin = levels[-1]
        g = lm.align(sel.xyz, levels[-1:], T0, st.lm_options, None)
        e = lm.align(sel.xyz, levels[-1:], r.T_map_cam.inverse(), st.lm_options, None)
        out[tag] = dict(sup_g=support_fraction(sel.xyz, fin, g.T_cam_map, st.lm_options, 0.5),
                        sup_e=support_fraction(sel.xyz, fin, e.T_cam_map, st.lm_options, 0.5),
                        cost_g=float(g.cost), cost_e=float(e.cost),
                        err_g=tuple(float(x) for x in g.T_cam_map.inverse().distance(q.T_map_cam)),
                        err_e=tuple(float(x) for x in e.T_cam_map.inverse().distance(q.T_map_cam)),
                        sep=tuple(float(x) for x in g.T_cam_map.inverse().distance(e.T_cam_map.inverse())))
    rows.append(out)
pickle.dump(rows, open(sys.argv[2], 'wb'))
for tag in ('sel_gt', 'sel_eng'):
    x = [r[tag] for r in rows]
    far = [a for a in x if a['sep'][1] > 0.3]
    print(tag, 'queries', len(x), 'minima > 0.3 deg apart', len(far),
          '| among them cost lower at the truth-side minimum', sum(a['cost_g'] < a['cost_e'] for a in far),
          ', support higher there', sum(a['sup_g'] > a['sup_e'] for a in far),
          '| median rot err truth-side', round(float(np.median([a['err_g'][1] for a in far])), 3),
          'engine-side', round(float(np.median([a['err_e'][1] for a in far])), 3))
