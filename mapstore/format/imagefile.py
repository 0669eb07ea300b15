"""Sniffing encoded image files (PNG, JPEG) without decoding them: kind and pixel size.

The one implementation lives in the bottom layer (``cloudvision_vps.geometry.imagefile``,
shared with the robot SDK and the server); the map format uses it from here.
"""
from cloudvision_vps.geometry.imagefile import JPEG_MAGIC, PNG_MAGIC, image_kind, image_size

__all__ = ["PNG_MAGIC", "JPEG_MAGIC", "image_kind", "image_size"]
