"""Constant-velocity deskew of a LiDAR scan with per-point time.

``deskew(points, times, pose_at, t_ref)`` expresses every point in the sensor frame at
``t_ref``: the sensor's body twist between the poses at the first and last point time is
taken constant over the sweep (as kiss-icp's deskew does with its own motion estimate) and
applied per point through the SE(3) exponential. ``load_deskewed(scan, pose_at)`` does it for
a ``LidarScan`` that has ``load_timed``.
"""
from __future__ import annotations

import numpy as np

from cloudvision_vps.geometry import skew

from .recording import LidarScan, RecordingError


def _se3_exp_scaled(xi: np.ndarray, s: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """exp(s_i * xi) applied to pts[i] for every i (xi = (v, w) (6,), s (N,), pts (N, 3))."""
    v, w = xi[:3], xi[3:]
    th = float(np.linalg.norm(w))
    K = skew(w)
    Kp = pts @ K.T
    KKp = Kp @ K.T
    Kv, KKv = K @ v, K @ K @ v
    if th < 1e-9:
        a, b, c = s, 0.5 * s**2, s**3 / 6.0
    else:
        ts = th * s
        a = np.sin(ts) / th
        b = (1.0 - np.cos(ts)) / th**2
        c = (ts - np.sin(ts)) / th**3
    out = Kp
    out *= a[:, None]
    out += pts
    KKp *= b[:, None]
    out += KKp
    out += s[:, None] * v
    out += b[:, None] * Kv
    out += c[:, None] * KKv
    return out


def deskew(points: np.ndarray, times: np.ndarray, pose_at, t_ref: float,
           where: str = "") -> np.ndarray:
    """Constant-velocity deskew: -> the points (float32) expressed in the sensor frame at
    ``t_ref``. ``times`` are absolute per-point stamps (s); ``pose_at(t)`` gives
    T_world_sensor (or None outside its range). The motion is the body twist between the
    poses at the first and last point time (each clamped to where ``pose_at`` answers),
    assumed constant over the sweep, as in kiss-icp's deskew."""
    t0, t1 = float(times.min()), float(times.max())
    T_ref = pose_at(t_ref)
    if T_ref is None:
        raise RecordingError(where, f"no pose at the scan stamp {t_ref:.6f} to deskew with")
    T_a, T_b = pose_at(t0), pose_at(t1)
    if T_a is None:
        T_a, t0 = T_ref, t_ref
    if T_b is None:
        T_b, t1 = T_ref, t_ref
    if t1 - t0 <= 1e-9:
        return points
    xi = (T_a.inverse() @ T_b).log() / (t1 - t0)  # body twist of the sensor (per second)
    local = _se3_exp_scaled(xi, times - t0, np.asarray(points, np.float64))  # in frame at t0
    return (T_ref.inverse() @ T_a).transform(local).astype(np.float32)


def load_deskewed(scan: LidarScan, pose_at) -> tuple[np.ndarray, np.ndarray | None]:
    """The scan deskewed to its ``timestamp`` with ``pose_at(t) -> T_world_lidar`` (e.g.
    poses estimated by kiss-icp), or ``scan.load()`` when it has no per-point time."""
    if scan.load_timed is None or scan.timestamp is None:
        return scan.load()
    pts, inten, times = scan.load_timed()
    return deskew(pts, times, pose_at, scan.timestamp, scan.source), inten
