"""Session record (SIG=1.5 python ft_blur.py PREPARED). tum_from_truth with the query image blurred (Gaussian, sigma px) before the dense net."""
import os, sys
sys.path.insert(0, '/work/main/bench')
import numpy as np, cv2
import tum_from_truth as ft
from cloudvision_vps.server.engine import networks
S = float(os.environ.get("SIG", "1.5"))
orig = networks.DenseFeatureNet.__call__
def call(self, image, camera):
    return orig(self, cv2.GaussianBlur(image, (0, 0), S) if S > 0 else image, camera)
networks.DenseFeatureNet.__call__ = call
ft.main()
