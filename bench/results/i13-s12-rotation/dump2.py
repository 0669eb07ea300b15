"""Per query: every attempt (start/LM pose errors, support, source), the chosen one, verdict features,
status, confidence. python dump2.py QUERIES FORMAT PREPARED OUT.pkl [neg]"""
import sys, logging, pickle, time
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.engine import Localizer, PreparedMap, pipeline
qpath, fmt, prep, out = sys.argv[1:5]
neg = len(sys.argv) > 5
logging.basicConfig(level=logging.WARNING)
loc = Localizer.from_config({"num_threads": 1, "min_confidence": 0.0})
prepared = PreparedMap.load(prep)
qs = cd.read_queries(qpath, fmt, set() if neg else set(prepared.names), None)
rec = []
orig = pipeline.Localizer._align
def _align(self, q, start, sel, levels, refs):
    a = orig(self, q, start, sel, levels, refs)
    rec.append(dict(start=start.T_cam_map.inverse().matrix(), src=start.source,
                    T=a.result.T_cam_map.inverse().matrix(), sup=a.support, ok=a.result.success))
    return a
pipeline.Localizer._align = _align
rows = []
for q in qs.queries:
    rec.clear()
    c0 = time.process_time()
    r = loc.localize(prepared, q.load_rgb(), q.camera)
    cpu = time.process_time() - c0
    err = lambda M: tuple(float(x) for x in Pose.from_matrix(M, check=False).distance(q.T_map_cam))
    atts = [dict(a, e_start=err(a['start']), e_T=err(a['T'])) for a in rec]
    d = r.details
    rows.append(dict(name=q.name, status=r.status, conf=r.confidence, message=r.message, neg=neg,
                     err=None if r.T_map_cam is None else err(r.T_map_cam.matrix()),
                     best=d.get('best'), support=d.get('support'), sparse=d.get('sparse'),
                     vf=d.get('verdict_features'), atts=atts, cpu=cpu))
pickle.dump(rows, open(out, 'wb'))
print(out, len(rows), sum(r['status'] == 'localized' for r in rows))
