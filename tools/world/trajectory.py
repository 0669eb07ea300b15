"""Smooth closed trajectories with robot-like motion.

``LoopPath`` turns the layout's closed polyline into a smooth (Gaussian-smoothed, arc-length
parametrised) curve. Runs sample it at 10 Hz with a speed that drops in turns, plus smooth
random heading, roll/pitch and height jitter. Bases follow ROS REP-103: x forward, y left, z up.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from cloudvision_vps.geometry import Pose

RATE_HZ = 10.0
DS = 0.02                      # m, resampling step of the smooth path


def rot_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (3, 3)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    Ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    Rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


class LoopPath:
    """A smooth closed curve in the floor plane from a closed polyline (K, 2)."""

    def __init__(self, loop: np.ndarray, smoothing_m: float):
        P = np.asarray(loop, np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or len(P) < 3:
            raise ValueError(f"loop must be (K >= 3, 2), got {P.shape}")
        closed = np.vstack([P, P[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        s = np.concatenate([[0], np.cumsum(seg)])
        n = max(int(s[-1] / DS), 16)
        q = np.linspace(0, s[-1], n, endpoint=False)
        dense = np.stack([np.interp(q, s, closed[:, 0]), np.interp(q, s, closed[:, 1])], -1)
        if smoothing_m > 0:
            sig = smoothing_m / (s[-1] / n)
            r = int(np.ceil(3 * sig))
            k = np.exp(-0.5 * (np.arange(-r, r + 1) / sig) ** 2)
            k /= k.sum()
            ext = np.concatenate([dense[-r:], dense, dense[:r]]) if r else dense
            dense = np.stack([np.convolve(ext[:, i], k, mode="valid") for i in range(2)], -1)
        closed = np.vstack([dense, dense[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        self._s = np.concatenate([[0], np.cumsum(seg)])
        self.length = float(self._s[-1])
        self._xy = closed
        d = np.gradient(np.vstack([dense[-1:], dense, dense[:1]]), axis=0)[1:-1]
        dd = np.gradient(np.vstack([d[-1:], d, d[:1]]), axis=0)[1:-1]
        self._heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self._curv = (d[:, 0] * dd[:, 1] - d[:, 1] * dd[:, 0]) / np.linalg.norm(d, axis=1) ** 3

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc lengths (N,) (wrapped) -> points (N, 2), heading (N,) rad, curvature (N,) 1/m."""
        s = np.mod(np.asarray(s, np.float64), self.length)
        xy = np.stack([np.interp(s, self._s, self._xy[:, i]) for i in range(2)], -1)
        h_ext = np.concatenate([self._heading, self._heading[:1] + (self._heading[-1] - self._heading[0])
                                + (self._heading[1] - self._heading[0])])
        head = np.interp(s, self._s, h_ext)
        curv = np.interp(s, self._s, np.concatenate([self._curv, self._curv[:1]]))
        return xy, head, curv


def smooth_signal(rng: np.random.Generator, t: np.ndarray, std: float, timescale_s: float,
                  n_waves: int = 6) -> np.ndarray:
    """A smooth random signal (N,) with standard deviation ~``std`` varying over
    ``timescale_s`` (sum of sinusoids with random periods in [timescale, 4 timescale])."""
    t = np.asarray(t, np.float64)
    out = np.zeros_like(t)
    periods = rng.uniform(timescale_s, 4 * timescale_s, n_waves)
    phases = rng.uniform(0, 2 * np.pi, n_waves)
    amps = rng.uniform(0.5, 1.0, n_waves)
    for p, ph, a in zip(periods, phases, amps):
        out += a * np.sin(2 * np.pi * t / p + ph)
    return out * std / np.sqrt(0.5 * np.sum(amps ** 2))


def arc_positions(path: LoopPath, n_frames: int, rng: np.random.Generator, s0: float = 0.0,
                  turn_slowdown: float = 0.5, speed_noise: float = 0.15, rate_hz: float = RATE_HZ,
                  max_speed: float = 1.5) -> tuple[np.ndarray, float]:
    """Arc lengths (n,) of ``n_frames`` samples at ``rate_hz`` from ``s0``, slower in turns and
    with smooth speed changes. The run covers the whole loop once when that needs a mean
    speed of at most ``max_speed`` m/s, else the part of it driven at ``max_speed``.
    Returns (s, mean speed m/s)."""
    if n_frames < 2:
        raise ValueError(f"need at least 2 frames, got {n_frames}")
    duration = n_frames / rate_hz
    covered = min(path.length, max_speed * duration)
    q = np.linspace(0, covered, 4000, endpoint=False)
    _, _, k = path.at(q + s0)
    rel = 1.0 / (1.0 + turn_slowdown * np.clip(np.abs(k), 0, 2.0))
    rel *= np.exp(smooth_signal(rng, q, speed_noise, path.length / 8))
    tau = np.concatenate([[0], np.cumsum(np.full(len(q), covered / len(q)) / rel)])
    tau *= duration / tau[-1]
    t = np.arange(n_frames) / rate_hz
    s = np.interp(t, tau, np.concatenate([q, [covered]])) + s0
    return s, covered / duration


def base_poses(path: LoopPath, s: np.ndarray, lateral: np.ndarray, yaw_offset: np.ndarray,
               roll: np.ndarray, pitch: np.ndarray, z: np.ndarray) -> list[Pose]:
    """T_world_base per sample: on the path at ``s`` shifted ``lateral`` m to the left, heading
    along the path plus ``yaw_offset`` (rad), with ``roll``/``pitch`` (rad) and height ``z``."""
    xy, head, _ = path.at(s)
    left = np.stack([-np.sin(head), np.cos(head)], -1)
    xy = xy + left * lateral[:, None]
    return [Pose(rot_zyx(h + dy, p, r), np.array([x, y, zz]))
            for (x, y), h, dy, p, r, zz in zip(xy, head, yaw_offset, pitch, roll, z)]


def clear_lateral(path: LoopPath, s: np.ndarray, lateral: np.ndarray, height: float,
                  distance_fn: Callable[[np.ndarray], np.ndarray], clearance: float) -> np.ndarray:
    """Shrink ``lateral`` (n,) towards 0 where the point at ``height`` would come closer than
    ``clearance`` m to the scene (``distance_fn``: (N, 3) -> (N,)); the result is smoothed so
    the run stays smooth. The path itself (lateral 0) is assumed free."""
    xy, head, _ = path.at(s)
    left = np.stack([-np.sin(head), np.cos(head)], -1)
    scales = np.linspace(1.0, 0.0, 21)
    best = np.zeros(len(s))
    for sc in scales[::-1]:                      # from 0 upwards: largest free scale, contiguous
        p = xy + left * (lateral * sc)[:, None]
        ok = distance_fn(np.column_stack([p, np.full(len(p), height)])) >= clearance
        ok |= sc == 0.0
        best = np.where(ok & (best >= sc - 0.051), sc, best)
    # running minimum over +-2 s, then a moving average over +-1 s: every averaged value is
    # <= the free scale at the centre sample, so the result is smooth and still clear
    n = len(best)
    w = max(1, min(int(RATE_HZ), n // 8))
    idx = np.arange(n)[:, None]
    mins = best[(idx + np.arange(-2 * w, 2 * w + 1)[None]) % n].min(axis=1)
    return lateral * mins[(idx + np.arange(-w, w + 1)[None]) % n].mean(axis=1)
