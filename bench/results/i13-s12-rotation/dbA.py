"""Session record (python dbA.py MAP [SCALE] [rate|delta]). The default map with its database images' rotations moved to R(t) exp(A w(t)) (camera frame,
A per axis from bench/tum_from_truth.py), the points unchanged; queries evaluated on both."""
import sys, logging, copy
sys.path.insert(0, '/work/main/bench')
import numpy as np
from scipy.spatial.transform import Rotation as R, Slerp
import calibrate_dump as cd
from cloudvision_vps.geometry import Pose
from cloudvision_vps.mapstore.format.reader import read_map
from cloudvision_vps.server.engine import Localizer
logging.basicConfig(level=logging.WARNING)
MAP = sys.argv[1]; scale = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
A = scale * np.diag([-0.0185, -0.0023, -0.0054])
# delta: a constant camera-frame rotation instead, the mean of the map's pose-check corrections
DELTA = np.radians(scale * np.array([-0.521, -0.139, 0.229])) if sys.argv[3:4] == ['delta'] else None
gt = np.loadtxt('/work/shared/data/tum-fr1-rpy/groundtruth.txt', comments='#')
sl = Slerp(gt[:, 0], R.from_quat(gt[:, 4:8]))
loc = Localizer.from_config({"num_threads": 1})
md = read_map(MAP)
qs = cd.read_queries('/work/shared/data/tum-fr1-rpy', 'tum', set(), None)
def evalq(P, tag):
    res = []
    for q in qs.queries:
        r = loc.localize(P, q.load_rgb(), q.camera)
        res.append(None if r.T_map_cam is None else tuple(float(x) for x in r.T_map_cam.distance(q.T_map_cam)))
    ok = sum(e is not None and e[0] < .05 and e[1] < 2 for e in res)
    allr = [e[1] if e else np.inf for e in res]; allt = [e[0] if e else np.inf for e in res]
    print(f"{tag}: (5 cm, 2 deg) {ok}/116, median {np.median(allt)*100:.2f} cm / {np.median(allr):.3f} deg, localized {sum(e is not None for e in res)}", flush=True)
    return res
base = evalq(loc.prepare_map(md), 'default map')
md2 = copy.copy(md); md2.images = []
for im in md.images:
    t = cd.stamp(im.name); t = min(max(t, gt[0, 0] + 0.01), gt[-1, 0] - 0.01)
    w = (sl([t - 0.01])[0].inv() * sl([t + 0.01])[0]).as_rotvec() / 0.02
    M = im.T_map_cam.matrix().copy(); M[:3, :3] = M[:3, :3] @ R.from_rotvec(A @ w if DELTA is None else DELTA).as_matrix()
    im2 = copy.copy(im); im2.T_map_cam = Pose.from_matrix(M); md2.images.append(im2)
new = evalq(loc.prepare_map(md2), f'database rotations at R exp({scale:g} {"A w" if DELTA is None else "delta"})')
