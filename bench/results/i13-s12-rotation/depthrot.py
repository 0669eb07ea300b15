"""Session record: cloudvision eval with tum-fr1-rpy's depth placed through T_cam_depth = a rotation
(env DROT="x,y,z" degrees, camera axes): a constant colour-to-depth rotation."""
import dataclasses, os, sys
import numpy as np
from scipy.spatial.transform import Rotation
from cloudvision_vps.geometry import Pose
from cloudvision_vps.mapstore.readers import tum
rv = np.radians([float(x) for x in os.environ["DROT"].split(",")])
M = np.eye(4); M[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
T_cam_depth = Pose.from_matrix(M)
_orig = tum.read_tum_rgbd
def read_tum_rgbd(root, camera=None, depth_intrinsics=None, poses=None, max_dt=0.02):
    rec = _orig(root, camera, depth_intrinsics, poses, max_dt)
    for f in rec.frames:
        f.depth = dataclasses.replace(f.depth, T_cam_depth=T_cam_depth)
    return rec
tum.read_tum_rgbd = read_tum_rgbd
from cloudvision_vps.cli.main import main
sys.exit(main(sys.argv[1:]))
