"""Cheap, deterministic feature-level metrics of a dense-features ONNX model on held-out pairs.

Per level, over correspondences of rendered view pairs (:mod:`.pairs`, full 640 x 480 views):

* ``nn_acc``: fraction whose nearest neighbour (largest dot product) among B's feature pixels
  in a 9 x 9 window around the true point lies within 1 level pixel of it;
* ``basin_px``: median radius, in full-resolution pixels, over which the alignment cost
  ``1 - <f_A(p), f_B(p_B + d * dir)>`` keeps rising when moving away from the true point
  ``p_B`` along +-x and +-y (steps of 0.5 level pixels up to 8); a wide basin lets the
  Levenberg-Marquardt alignment converge from farther away;
* ``support``: fraction whose squared feature residual at the true point is below
  ``support_threshold`` (0.5, the engine's ``verify.INLIER_THRESHOLD``: what its verification
  counts);
* the same with view B photometrically changed (``photometric``: gain 0.6, gamma 1.3), to see
  exposure robustness;
* ``runtime_ms``: median onnxruntime time at 640 x 480 (one and two threads).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera

from .pairs import Pair, PairConfig, correspondences, make_pairs

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MetricsConfig:
    num_pairs: int = 12
    points_per_pair: int = 300
    window: int = 4               # half-size of the nearest-neighbour window (9 x 9)
    basin_max: float = 8.0        # level pixels
    basin_step: float = 0.5
    photometric: tuple[float, float] = (0.6, 1.3)  # (gain, gamma) applied to view B
    support_threshold: float = 0.5   # squared residual counted as support (EngineConfig's)
    seed: int = 7


def held_out_pairs(world_dir: Path, conf: MetricsConfig = MetricsConfig()) -> list[Pair]:
    """Full-view (640 x 480, focal 525) pairs of ``world_dir``, deterministic for conf.seed."""
    pc = PairConfig(crop_hw=(480, 640), focal_scale=(1.0, 1.0))
    return make_pairs([Path(world_dir)], conf.num_pairs, conf.seed, pc)


def rgbd_pairs(folder: Path, gap: int = 10, num_pairs: int = 12) -> list[Pair]:
    """Pairs (frame k, frame k + gap) of a 7-Scenes folder with correspondences from the depth
    PNGs and the ground-truth poses. The colour camera is taken as nominal 525 / 525 / 319.5 /
    239.5 and the depth as registered to it, which it is not (a few pixels of error, more at
    depth edges): read the numbers as a relative comparison between models."""
    import cv2

    from cloudvision_vps.mapstore.readers.sevenscenes import read_pose

    folder = Path(folder)
    frames = sorted(p.name[:-len(".color.png")] for p in folder.glob("frame-*.color.png"))
    if len(frames) <= gap:
        raise ValueError(f"{folder}: {len(frames)} frames, need more than gap={gap}")
    cam = Camera.pinhole(640, 480, 525.0, 525.0, 319.5, 239.5)
    starts = np.linspace(0, len(frames) - gap - 1, min(num_pairs, len(frames) - gap)).astype(int)
    pairs = []

    def load(name):
        bgr = cv2.imread(str(folder / f"{name}.color.png"), cv2.IMREAD_COLOR)
        d = cv2.imread(str(folder / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED)
        if bgr is None or d is None or bgr.shape[:2] != (480, 640) or d.shape != (480, 640):
            raise ValueError(f"{folder}/{name}: needs 640x480 colour and depth PNGs")
        depth = np.where(d == 65535, 0, d).astype(np.float32) / 1000.0
        return bgr[..., ::-1].copy(), depth, read_pose(folder / f"{name}.pose.txt")

    for k in starts:
        rgb_a, depth_a, T_world_a = load(frames[k])
        rgb_b, depth_b, T_world_b = load(frames[k + gap])
        T_a_b = T_world_a.inverse() @ T_world_b
        uv_b, valid = correspondences(cam, depth_a, cam, depth_b, T_a_b.inverse(), (0.05, 0.03))
        pairs.append(Pair(rgb_a, rgb_b, uv_b, valid, T_a_b))
    return pairs


def bilinear(fmap: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """fmap (C, h, w) float32 sampled at uv (N, 2) level pixels -> (N, C); zeros outside."""
    if fmap.ndim != 3 or uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"bilinear: fmap must be (C, h, w) and uv (N, 2), got {fmap.shape}, {uv.shape}")
    c, h, w = fmap.shape
    x, y = uv[:, 0], uv[:, 1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    out = np.zeros((len(uv), c), np.float64)
    for dx in (0, 1):
        for dy in (0, 1):
            xi, yi = x0 + dx, y0 + dy
            wgt = (1 - np.abs(x - xi)) * (1 - np.abs(y - yi))
            ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            out[ok] += wgt[ok, None] * fmap[:, yi[ok], xi[ok]].T
    return out


def _level_metrics(fa, fb, la, lb, conf: MetricsConfig) -> dict:
    c, h, w = fb.shape
    qa = bilinear(fa, la)                                              # (N, C)
    inside = (lb[:, 0] >= 0) & (lb[:, 0] <= w - 1) & (lb[:, 1] >= 0) & (lb[:, 1] <= h - 1)
    qa, la, lb = qa[inside], la[inside], lb[inside]
    r = conf.window
    off = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)
    cand = np.round(lb)[:, None, :] + off[None]                         # (N, K, 2) integer
    ok = (cand[..., 0] >= 0) & (cand[..., 0] < w) & (cand[..., 1] >= 0) & (cand[..., 1] < h)
    ci = np.clip(cand.astype(int), 0, [w - 1, h - 1])
    fc = fb[:, ci[..., 1], ci[..., 0]]                                  # (C, N, K)
    score = np.where(ok, np.einsum("nc,cnk->nk", qa, fc), -np.inf)
    best = cand[np.arange(len(cand)), np.argmax(score, 1)]
    correct = np.linalg.norm(best - lb, axis=1) <= 1.0
    steps = np.arange(0.0, conf.basin_max + 1e-9, conf.basin_step)
    radii = []
    for direction in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        costs = np.stack([1 - (qa * bilinear(fb, lb + s * np.array(direction))).sum(1)
                          for s in steps], 1)                           # (N, S)
        falls = np.diff(costs, axis=1) <= 0
        first = np.where(falls.any(1), falls.argmax(1), len(steps) - 1)
        radii.append(steps[first])
    residual = np.sum((qa - bilinear(fb, lb)) ** 2, 1)                 # at the true point
    return {"n": int(len(qa)), "nn_acc": float(correct.mean()) if len(qa) else float("nan"),
            "basin_level_px": float(np.median(np.concatenate(radii))) if len(qa) else float("nan"),
            "support": float(np.mean(residual < conf.support_threshold)) if len(qa) else float("nan")}


def _photometric(rgb: np.ndarray, gain: float, gamma: float) -> np.ndarray:
    x = (rgb.astype(np.float32) / 255.0) ** gamma * gain
    return np.clip(np.round(x * 255), 0, 255).astype(np.uint8)


def feature_metrics(model_path: str | Path, pairs: list[Pair],
                    conf: MetricsConfig = MetricsConfig(), threads: int = 1) -> dict:
    """Metrics of one dense model on ``pairs``: {"levels": [{stride, clean, photometric}],
    "runtime_ms": {threads: ms}} (see the module docstring)."""
    from cloudvision_vps.server.engine.registry import model_metadata

    from .export import onnx_session, run_onnx

    session = onnx_session(model_path, threads)
    strides = [int(s) for s in model_metadata(session, model_path)["strides"]]
    rng = np.random.default_rng(conf.seed)
    acc: dict = {(k, v): [] for k in range(len(strides)) for v in ("clean", "photometric")}

    def run(rgb):
        outs = run_onnx(session, (rgb.astype(np.float32) / 255.0).transpose(2, 0, 1)[None])
        return [outs[f"features_{k}"][0] for k in range(len(strides))]

    for pair in pairs:
        ij = np.argwhere(pair.valid)
        pick = ij[rng.choice(len(ij), min(conf.points_per_pair, len(ij)), replace=False)]
        pa = np.stack([pick[:, 1], pick[:, 0]], -1).astype(np.float64)
        pb = pair.uv_b[pick[:, 0], pick[:, 1]].astype(np.float64)
        fa = run(pair.rgb_a)
        for variant, rgb_b in (("clean", pair.rgb_b),
                               ("photometric", _photometric(pair.rgb_b, *conf.photometric))):
            fb = run(rgb_b)
            for k, s in enumerate(strides):
                m = _level_metrics(fa[k], fb[k], (pa + 0.5) / s - 0.5, (pb + 0.5) / s - 0.5, conf)
                acc[(k, variant)].append(m)
    levels = []
    for k, s in enumerate(strides):
        row = {"stride": s}
        for variant in ("clean", "photometric"):
            ms = acc[(k, variant)]
            n = np.array([m["n"] for m in ms], float)
            row[variant] = {
                "nn_acc": float(np.average([m["nn_acc"] for m in ms], weights=n)),
                "basin_px": float(np.median([m["basin_level_px"] for m in ms]) * s),
                "support": float(np.average([m["support"] for m in ms], weights=n)),
                "points": int(n.sum()),
            }
        levels.append(row)
    return {"model": str(model_path), "levels": levels,
            "runtime_ms": {t: runtime_ms(model_path, t) for t in (1, 2)}}


def runtime_ms(model_path: str | Path, threads: int, hw: tuple[int, int] = (480, 640),
               repeats: int = 5) -> float:
    """Median wall time (ms) of one onnxruntime run on a (1, 3, H, W) image, after a warm-up."""
    from .export import onnx_session, run_onnx

    session = onnx_session(model_path, threads)
    image = np.random.default_rng(0).random((1, 3, *hw), dtype=np.float32)
    run_onnx(session, image)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_onnx(session, image)
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times))
