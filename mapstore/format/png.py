"""PNG encoding for synthetic maps and tests: the one implementation lives in the bottom
layer (``cloudvision_vps.geometry.imagefile``, shared with the robot SDK)."""
from cloudvision_vps.geometry.imagefile import encode_png

__all__ = ["encode_png"]
