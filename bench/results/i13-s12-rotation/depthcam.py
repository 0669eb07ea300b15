"""Session record: cloudvision eval with tum-fr1-rpy's depth back-projected through another camera
(env DEPTHCAM=colour: the colour camera itself, FULL_OPENCV with its distortion, since the Kinect
registers the depth to the raw colour image; DEPTHCAM=pinhole: its pinhole part; default 525)."""
import dataclasses, os, sys
from cloudvision_vps.mapstore.readers import tum
mode = os.environ.get("DEPTHCAM", "")
_orig = tum.read_tum_rgbd
def read_tum_rgbd(root, camera=None, depth_intrinsics=None, poses=None, max_dt=0.02):
    rec = _orig(root, camera, depth_intrinsics, poses, max_dt)
    if mode and camera is not None:
        from cloudvision_vps.geometry import Camera
        c = camera if mode == "colour" else Camera.pinhole(camera.width, camera.height, *camera.params[:4])
        for f in rec.frames:
            f.depth = dataclasses.replace(f.depth, camera=c)
    return rec
tum.read_tum_rgbd = read_tum_rgbd
from cloudvision_vps.cli.main import main
sys.exit(main(sys.argv[1:]))
