"""(A session record, 18 Dec: python gtstart.py PREPARED OUT.pkl; then drift.py OUT.pkl.)
From the ground-truth pose of each TUM query: where the engine's dense LM goes (the 2 finest levels, every level, the finest alone), with the support at the truth and at the result."""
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
    img = q.load_rgb(); timer = pipeline._Timer.start()
    qm = QueryMatches(st.initializer, img, prepared.keypoints)
    refs, _ = loc._references(prepared, img, None, st); qm.expect(refs)
    dense = loc.dense(img, q.camera)
    Q = pipeline._Query(prepared, q.camera, dense, qm, refs, st, timer)
    T0 = q.T_map_cam.inverse()
    sel, levels, rr = loc._select(Q, T0)
    out = dict(name=q.name, sup_gt=support_fraction(sel.xyz, levels[-1], T0, st.lm_options,
                                                    st.verifier.inlier_threshold))
    # dense alone (no PnP ran, so no keypoint anchors): the 2 finest levels as from a PnP start,
    # every level as from a rough start, the finest alone
    for tag, lv in [('fine', levels[-2:]), ('all', levels), ('finest', levels[-1:])]:
        res = lm.align(sel.xyz, lv, T0, st.lm_options, None)
        dt, dr = res.T_cam_map.inverse().distance(q.T_map_cam)
        out[tag] = (float(dt), float(dr), st.verifier.support(sel.xyz, levels[-1], st.lm_options, res))
        out[tag + '_T'] = res.T_cam_map.inverse().matrix()
    out['T_gt'] = q.T_map_cam.matrix()
    rows.append(out)
pickle.dump(rows, open(sys.argv[2], 'wb'))
for tag in ('fine', 'all', 'finest'):
    e = np.array([r[tag] for r in rows])
    print(f"{tag:13s} from the truth: median drift {np.median(e[:,0])*100:.2f} cm {np.median(e[:,1]):.3f} deg; within (5 cm, 2 deg) {np.mean((e[:,0]<.05)&(e[:,1]<2))*100:.1f} %; support {np.median(e[:,2]):.3f}")
print('support at the truth: median', np.median([r['sup_gt'] for r in rows]))
