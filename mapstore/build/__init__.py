"""Map building from scout recordings: poses, accumulated points, co-visibility.

``build_map(recording, BuildOptions(...)) -> MapData``. Heavy dependencies (open3d, kiss-icp,
cv2) are imported by the steps that need them.
"""
from .pipeline import DEFAULT_VOXEL, BuildOptions, build_map

__all__ = ["BuildOptions", "DEFAULT_VOXEL", "build_map"]
