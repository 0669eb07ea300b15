"""Per TUM query: final pose, and each attempt's start (PnP) pose and LM pose errors + support (session record; env LFP: pipeline.LEVELS_FROM_PNP, AW: anchor_weight)."""
import sys, logging, pickle
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from cloudvision_vps.server.engine import Localizer, PreparedMap, pipeline
SETS = {'tum': ('/work/shared/data/tum-fr1-rpy', 'tum', '/tmp/h6/prep-tum'),
        'small': ('/tmp/h6/small/robot', 'robot', '/tmp/h6/prep-small'),
        'office': ('/tmp/h6/office/robot', 'robot', '/tmp/h6/prep-office'),
        '7s': ('/work/shared/data/7scenes-redkitchen-50', '7scenes', '/tmp/h6/prep-7s')}
setname, out = sys.argv[1], sys.argv[2]
qpath, fmt, prep = SETS[setname]
logging.basicConfig(level=logging.WARNING)
import os
loc = Localizer.from_config({"num_threads": 1, "anchor_weight": float(os.environ.get("AW", "0.1"))})
prepared = PreparedMap.load(prep)
qs = cd.read_queries(qpath, fmt, set(prepared.names), None)
rec = []
orig = pipeline.Localizer._align
def _align(self, q, start, sel, levels, refs):
    a = orig(self, q, start, sel, levels, refs)
    rec.append(dict(start=start.T_cam_map.inverse().matrix(), src=start.source, T=a.result.T_cam_map.inverse().matrix(),
                    sup=a.support, ok=a.result.success))
    return a
pipeline.Localizer._align = _align
import os
if os.environ.get("LFP"): pipeline.LEVELS_FROM_PNP = int(os.environ["LFP"])
rows = []
for q in qs.queries:
    rec.clear()
    r = loc.localize(prepared, q.load_rgb(), q.camera)
    def err(M):
        from cloudvision_vps.geometry import Pose
        P = Pose.from_matrix(M) if hasattr(Pose, 'from_matrix') else Pose(M[:3, :3], M[:3, 3])
        dt, dr = P.distance(q.T_map_cam); return float(dt), float(dr)
    atts = [dict(a, e_start=err(a['start']), e_T=err(a['T'])) for a in rec]
    rows.append(dict(name=q.name, status=r.status, conf=r.confidence, err=None if r.T_map_cam is None else err(r.T_map_cam.matrix()),
                     best=r.details.get('best'), support=r.details.get('support'), sparse=r.details.get('sparse'), atts=atts,
                     truth=q.T_map_cam.matrix()))
pickle.dump(rows, open(out, 'wb'))
