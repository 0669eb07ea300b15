"""Session record (SIG=1.5 python dump_blur.py QUERIES tum PREPARED OUT.pkl): dump2.py with the query image blurred before the dense net only."""
import os, sys
import cv2
from cloudvision_vps.server.engine import networks
S = float(os.environ.get("SIG", "1.5"))
_dense_orig = networks.DenseFeatureNet.__call__
def call(self, image, camera):
    return _dense_orig(self, cv2.GaussianBlur(image, (0, 0), S) if S > 0 else image, camera)
networks.DenseFeatureNet.__call__ = call
sys.argv = [sys.argv[0]] + sys.argv[1:]
exec(open('/tmp/s12/dump2.py').read())
