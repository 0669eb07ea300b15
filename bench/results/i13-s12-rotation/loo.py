"""Leave-one-out re-localization of each database image against the rest of the map, then the
map re-prepared with those poses for the reference features; queries evaluated on both."""
import sys, logging, pickle, time, copy
sys.path.insert(0, '/work/main/bench')
import numpy as np
import calibrate_dump as cd
from cloudvision_vps.geometry import Pose
from cloudvision_vps.mapstore.format.reader import read_map
from cloudvision_vps.server.engine import Localizer, pipeline
import cv2
MAP = sys.argv[1]; out = sys.argv[2]; iters = int(sys.argv[3]) if len(sys.argv) > 3 else 1
min_sup = float(sys.argv[4]) if len(sys.argv) > 4 else 0.0
logging.basicConfig(level=logging.WARNING)
loc = Localizer.from_config({"num_threads": 1})
md = read_map(MAP)
names = [im.name for im in md.images]
def decode(im):
    a = cv2.imdecode(np.frombuffer(im.data, np.uint8), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(a[:, :, ::-1])
excl = {'i': None}
o_ref = pipeline.Localizer._references
def _references(self, prepared, image, prior, st):
    refs, deeper = o_ref(self, prepared, image, prior, st)
    if excl['i'] is not None:
        refs = [r for r in refs if r != excl['i']]
        d0 = deeper
        deeper = lambda: [r for r in d0() if r != excl['i']]
    return refs, deeper
pipeline.Localizer._references = _references
o_sel = pipeline.Localizer._select
def _select(self, q, T_cam_map):
    if excl['i'] is None:
        return o_sel(self, q, T_cam_map)
    from cloudvision_vps.server.engine import retrieve, select
    st, prepared = q.st, q.prepared
    near = retrieve.references_near_prior(prepared.camera_centres, T_cam_map.inverse(), pipeline.ALIGN_REFERENCES + 1,
                                          pipeline.PRIOR_RADIUS_M, pipeline.PRIOR_ANGLE_DEG)
    refs = [int(i) for i in near if int(i) != excl['i']][:pipeline.ALIGN_REFERENCES]
    sel = select.gather(prepared, refs)
    sel = select.select_for_query(sel, q.camera, T_cam_map, st.alignment.max_points, np.random.default_rng(pipeline.SEED))
    return sel, self._levels(sel, q.dense, prepared), refs
pipeline.Localizer._select = _select
qs = cd.read_queries('/work/shared/data/tum-fr1-rpy', 'tum', set(), None)
imgs = [decode(im) for im in md.images]
def evalq(prepared, tag):
    excl['i'] = None
    res = []
    for q in qs.queries:
        r = loc.localize(prepared, q.load_rgb(), q.camera)
        e = None if r.T_map_cam is None else tuple(float(x) for x in r.T_map_cam.distance(q.T_map_cam))
        res.append((q.name, r.status, e, r.confidence))
    okk = sum(e is not None and e[0] < .05 and e[1] < 2 for _, _, e, _ in res)
    ts = [e[0] for _, s, e, _ in res if e]; rs = [e[1] for _, s, e, _ in res if e]
    print(f"{tag}: ok {okk}/116 med(loc) {np.median(ts)*100:.2f} cm {np.median(rs):.3f} deg", flush=True)
    return res
t0 = time.time()
P = loc.prepare_map(md)
hist = {'base': evalq(P, 'base')}
changes = []
for it in range(iters):
    new = []
    for i, im in enumerate(md.images):
        excl['i'] = i
        r = loc.localize(P, imgs[i], im.camera)
        if r.status == 'localized' and r.details['support'] >= min_sup:
            dt, dr = r.T_map_cam.distance(im.T_map_cam)
            new.append((i, r.T_map_cam, float(dt), float(dr), r.details['support']))
    excl['i'] = None
    dts = np.array([x[2] for x in new]); drs = np.array([x[3] for x in new])
    print(f"iter {it}: relocalized {len(new)}/{len(names)}; change median {np.median(dts)*100:.2f} cm {np.median(drs):.3f} deg, p90 {np.percentile(drs,90):.3f}", flush=True)
    md2 = copy.copy(md); md2.images = list(md.images)
    for i, T, dt, dr, s in new:
        md2.images[i] = copy.copy(md.images[i]); md2.images[i].T_map_cam = T
    md = md2
    changes.append(new)
    P = loc.prepare_map(md)
    hist[f'it{it}'] = evalq(P, f'iter {it}')
pickle.dump(dict(hist=hist, changes=[[(i, T.matrix(), dt, dr, s) for i, T, dt, dr, s in c] for c in changes]), open(out, 'wb'))
print('done', time.time() - t0)
