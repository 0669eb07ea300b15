"""Parsers shared by the readers: pose files, intrinsics, depth PNGs, image sizes.

Every parser raises ``RecordingError`` naming the file (and line) and the problem.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .recording import RecordingError

#: Rotation matrices read from files may carry a little rounding; beyond this they are rejected.
ROTATION_ATOL = 1e-3


def pose_from_matrix(M: np.ndarray, where: str) -> Pose:
    """A (3, 4) or (4, 4) matrix -> Pose, re-orthonormalised if it is within ROTATION_ATOL
    of a rotation; otherwise RecordingError('... is not a rigid transform')."""
    from cloudvision_vps.geometry import project_to_so3

    M = np.asarray(M, dtype=np.float64)
    if not np.all(np.isfinite(M)):
        raise RecordingError(where, "pose has non-finite entries")
    if M.shape == (4, 4) and not np.allclose(M[3], [0, 0, 0, 1], atol=1e-6):
        raise RecordingError(where, f"pose is not a rigid transform (last row {M[3].tolist()})")
    R = M[:3, :3]
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > ROTATION_ATOL or np.linalg.det(R) <= 0:
        raise RecordingError(
            where, f"pose is not a rigid transform (max |R R^T - I| = {err:.2e}, "
            f"det = {np.linalg.det(R):.4f})"
        )
    return Pose(project_to_so3(R), M[:3, 3])


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise RecordingError(path, "file not found")
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(path, f"cannot read: {exc}") from None


def read_kitti_poses(path: Path) -> list[Pose]:
    """KITTI poses: one line of 12 numbers (3x4 row-major, camera-to-world) per frame."""
    poses = []
    for i, line in enumerate(_read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        try:
            v = np.array(line.split(), dtype=np.float64)
        except ValueError:
            raise RecordingError(f"{path}:{i}", "pose line is not numbers") from None
        if v.size != 12:
            raise RecordingError(f"{path}:{i}", f"pose line needs 12 numbers, got {v.size}")
        poses.append(pose_from_matrix(v.reshape(3, 4), f"{path}:{i}"))
    if not poses:
        raise RecordingError(path, "no poses")
    return poses


def read_tum_trajectory(path: Path) -> tuple[np.ndarray, list[Pose]]:
    """TUM trajectory ``timestamp tx ty tz qx qy qz qw`` -> (times (N,) float64, poses),
    sorted by time; '#' lines are comments."""
    from cloudvision_vps.geometry import quat_xyzw_to_rotmat

    times, poses = [], []
    for i, line in enumerate(_read_text(path).splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            v = np.array(s.replace(",", " ").split(), dtype=np.float64)
        except ValueError:
            raise RecordingError(f"{path}:{i}", "trajectory line is not numbers") from None
        if v.size != 8:
            raise RecordingError(f"{path}:{i}", f"TUM line needs 8 numbers, got {v.size}")
        q = v[4:8]
        if not np.all(np.isfinite(v)) or abs(np.linalg.norm(q) - 1.0) > 1e-2:
            raise RecordingError(
                f"{path}:{i}", f"pose is not a rigid transform (|q| = {np.linalg.norm(q):.4f})"
            )
        times.append(v[0])
        poses.append(Pose(quat_xyzw_to_rotmat(q), v[1:4]))
    if not poses:
        raise RecordingError(path, "no poses")
    t = np.asarray(times)
    order = np.argsort(t, kind="stable")
    t = t[order]
    if np.any(np.diff(t) <= 0):
        raise RecordingError(path, "timestamps are not strictly increasing (duplicates?)")
    return t, [poses[k] for k in order]


def read_times(path: Path, count: int | None = None) -> np.ndarray:
    """One timestamp (seconds) per line -> (N,) float64; checks the count when given."""
    try:
        t = np.array(_read_text(path).split(), dtype=np.float64)
    except ValueError:
        raise RecordingError(path, "timestamps are not numbers") from None
    if count is not None and t.size != count:
        raise RecordingError(path, f"has {t.size} timestamps for {count} frames")
    return t


def parse_intrinsics(text: str, where: str) -> tuple[float, float, float, float]:
    """'fx,fy,cx,cy' (comma or space separated) or a 3x3 K (9 numbers) -> (fx, fy, cx, cy)."""
    try:
        v = np.array(text.replace(",", " ").split(), dtype=np.float64)
    except ValueError:
        raise RecordingError(where, f"intrinsics are not numbers: {text!r}") from None
    if v.size == 9:
        return float(v[0]), float(v[4]), float(v[2]), float(v[5])
    if v.size == 4:
        return tuple(float(x) for x in v)  # type: ignore[return-value]
    raise RecordingError(where, f"intrinsics need fx,fy,cx,cy or a 3x3 K, got {v.size} numbers")


def parse_camera_spec(spec: str, width: int, height: int, where: str = "--camera") -> Camera:
    """'MODEL:p1,p2,...' (COLMAP model and parameter order) -> Camera of the given size."""
    if ":" not in spec:
        raise RecordingError(where, f"expected MODEL:p1,p2,..., got {spec!r}")
    model, params = spec.split(":", 1)
    try:
        p = [float(x) for x in params.replace(" ", "").split(",") if x]
        return Camera(model.strip().upper(), width, height, p)
    except ValueError as exc:
        raise RecordingError(where, str(exc)) from None


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG or JPEG file from its header (no decoding; the one header
    parser, ``cloudvision_vps.geometry.imagefile``)."""
    from cloudvision_vps.geometry.imagefile import image_size as header_size

    if not path.is_file():
        raise RecordingError(path, "image not found")
    try:
        return header_size(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise RecordingError(path, f"unreadable image: {exc}") from None


def read_depth_png(path: Path, scale: float, invalid: tuple[int, ...] = (0, 65535)) -> np.ndarray:
    """A uint16 depth PNG -> (H, W) float32 metres (value / scale), 0 where invalid."""
    import cv2

    if not path.is_file():
        raise RecordingError(path, "depth image not found")
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise RecordingError(path, "unreadable depth image")
    if d.ndim != 2 or d.dtype != np.uint16:
        raise RecordingError(path, f"depth must be a 1-channel uint16 PNG, got {d.dtype} {d.shape}")
    valid = np.ones(d.shape, bool)
    for v in invalid:
        valid &= d != v
    return np.where(valid, d.astype(np.float32) / np.float32(scale), np.float32(0.0))


def read_kitti_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """KITTI velodyne .bin (float32 x, y, z, reflectance) -> ((N, 3) float32, (N,) float32)."""
    if not path.is_file():
        raise RecordingError(path, "scan not found")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size == 0:
        raise RecordingError(path, "scan is empty")
    if raw.size % 4:
        raise RecordingError(path, f"size {raw.size * 4} bytes is not a multiple of 16 (x, y, z, i)")
    pts = raw.reshape(-1, 4)
    ok = np.all(np.isfinite(pts[:, :3]), axis=1)
    return np.ascontiguousarray(pts[ok, :3]), np.ascontiguousarray(pts[ok, 3])


def read_point_cloud_file(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """PLY/PCD through open3d -> ((N, 3) float32, None)."""
    import open3d as o3d

    if not path.is_file():
        raise RecordingError(path, "point cloud not found")
    pcd = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(pcd.points, dtype=np.float32)
    if pts.size == 0:
        raise RecordingError(path, "point cloud is empty or unreadable")
    return pts, None


def nearest_index(times: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each t, the index of the nearest of sorted ``times`` and the |difference|."""
    times = np.asarray(times, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    j = np.clip(np.searchsorted(times, t), 1, max(len(times) - 1, 1))
    left = np.clip(j - 1, 0, len(times) - 1)
    right = np.clip(j, 0, len(times) - 1)
    pick = np.where(np.abs(times[left] - t) <= np.abs(times[right] - t), left, right)
    return pick, np.abs(times[pick] - t)


def read_pose_file(path: Path, times: np.ndarray | None, count: int) -> list[Pose]:
    """Camera-to-world poses for ``count`` frames from a KITTI file (12 numbers a line, one
    line per frame) or a TUM trajectory (8 numbers a line, interpolated on SE(3) at ``times``).
    The format is told by the number of columns of the first data line."""
    from cloudvision_vps.geometry import interpolate_poses

    first = next(
        (s for s in _read_text(path).splitlines() if s.strip() and not s.lstrip().startswith("#")),
        "",
    )
    ncol = len(first.replace(",", " ").split())
    if ncol == 12:
        poses = read_kitti_poses(path)
        if len(poses) != count:
            raise RecordingError(path, f"has {len(poses)} poses for {count} frames")
        return poses
    if ncol == 8:
        if times is None:
            raise RecordingError(path, "a TUM trajectory needs frame timestamps to interpolate at")
        t, poses = read_tum_trajectory(path)
        try:
            return interpolate_poses(t, poses, times)
        except ValueError as exc:
            raise RecordingError(path, f"cannot interpolate at the frame times: {exc}") from None
    raise RecordingError(path, f"not a KITTI (12 columns) or TUM (8 columns) pose file ({ncol} columns)")
