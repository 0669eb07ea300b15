import sys, time, logging
logging.basicConfig(level=logging.INFO)
from cloudvision_vps.mapstore.readers import read_recording
from cloudvision_vps.mapstore.build import select
from cloudvision_vps.mapstore.build.consistency import pose_consistency
fmt, src = sys.argv[1], sys.argv[2]
kw = {}
if fmt == 'tum-rgbd':
    kw = dict(camera_model=None) if False else {}
rec = read_recording(src, fmt)
if len(sys.argv) > 3:
    rec = rec.subset(select.parse_frame_range(sys.argv[3], len(rec.frames)))
every = int(sys.argv[4]) if len(sys.argv) > 4 else 5
T = [f.T_world_cam for f in rec.frames]
TL = None
if rec.kind == 'lidar':
    TL = [f.lidar.T_world_lidar or f.T_world_cam @ f.lidar.T_cam_lidar for f in rec.frames]
db = select.select_every(len(rec.frames), every)
sp = {'depth': 0.02, 'lidar': 0.05}[rec.kind]
out = pose_consistency(rec, T, TL, db, sp)
print({k: v for k, v in out.items() if k not in ('corrections', 'covariance')})
import numpy as np; d=np.sqrt(np.diag(out["covariance"])); print("sd mm", d[:3]*1e3, "deg", np.degrees(d[3:]))
import json
if len(sys.argv) > 5:
    json.dump({k: v for k, v in out.items()}, open(sys.argv[5], 'w'))
