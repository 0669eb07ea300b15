"""Session record (python anclow.py PREPARED OUT.pkl; env AW). Experiment: for each attempt from a PnP start, also the finest level re-run with the keypoint
anchors (weight AW) from the engine's result; errors of both by support (chosen attempts)."""
import os, sys, logging, pickle
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.engine import Localizer, PreparedMap, pipeline, lm
logging.basicConfig(level=logging.WARNING)
AW = [float(x) for x in os.environ.get("AW", "0.1,0.3,1.0").split(",")]
loc = Localizer.from_config({"num_threads": 1})
prepared = PreparedMap.load(sys.argv[1])
qs = cd.read_queries('/work/shared/data/tum-fr1-rpy', 'tum', set(prepared.names), None)
rec = []
orig = pipeline.Localizer._align
def _align(self, q, start, sel, levels, refs):
    a = orig(self, q, start, sel, levels, refs)
    alt = {}
    if not start.all_levels and a.result.success:
        obj, img, _ = q.qm.consistent(q.camera, a.result.T_cam_map, pipeline.ANCHOR_THRESHOLD_PX)
        for w in AW:
            if len(obj) >= 6:
                anc = lm.Anchors(obj, img, q.camera, w, pipeline.ANCHOR_SCALE_PX)
                r2 = lm.align(sel.xyz, levels[-1:], a.result.T_cam_map, q.st.lm_options, anc)
                alt[w] = r2.T_cam_map.inverse().matrix()
    rec.append(dict(T=a.result.T_cam_map.inverse().matrix(), sup=a.support, alt=alt))
    return a
pipeline.Localizer._align = _align
rows = []
for q in qs.queries:
    rec.clear()
    r = loc.localize(prepared, q.load_rgb(), q.camera)
    if r.status != 'localized': rows.append(None); continue
    a = rec[r.details['best']]
    err = lambda M: tuple(float(x) for x in Pose.from_matrix(M, check=False).distance(q.T_map_cam))
    rows.append(dict(sup=a['sup'], e=err(a['T']), alt={w: err(M) for w, M in a['alt'].items()}))
pickle.dump(rows, open(sys.argv[2], 'wb'))
ok = lambda e: e[0] < .05 and e[1] < 2
L = [r for r in rows if r]
for lo, hi in [(0, .2), (.2, .5), (.5, 1.01), (0, 1.01)]:
    m = [r for r in L if lo <= r['sup'] < hi]
    s = f"support {lo}-{hi}: n {len(m)} engine rot {np.median([r['e'][1] for r in m]):.3f} ok {sum(ok(r['e']) for r in m)}"
    for w in AW:
        mm = [r for r in m if w in r['alt']]
        s += f" | finest+anchors {w}: rot {np.median([r['alt'][w][1] for r in mm]):.3f} ok {sum(ok(r['alt'][w]) for r in mm)} (of {len(mm)})"
    print(s)
