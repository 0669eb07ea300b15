"""Geometry core: rigid transforms, rotations, camera models, pose metrics (numpy only)."""
from .camera import PARAM_NAMES, Camera
from .metrics import RECALL_THRESHOLDS, pose_errors, recall_table
from .pose import Pose, interpolate_poses
from .so3 import (
    project_to_so3,
    quat_xyzw_to_rotmat,
    rotation_angle_deg,
    rotmat_to_quat_xyzw,
    skew,
    so3_exp,
    so3_log,
)

__all__ = [
    "Camera", "PARAM_NAMES", "Pose", "interpolate_poses", "project_to_so3",
    "quat_xyzw_to_rotmat", "rotmat_to_quat_xyzw", "rotation_angle_deg", "skew", "so3_exp",
    "so3_log", "pose_errors", "recall_table", "RECALL_THRESHOLDS",
]
