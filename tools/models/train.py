"""Train :class:`.unet_lite.UNetLite` from scratch on rendered view pairs of synthetic worlds.

Recipe (``train_cnn``): generate the training worlds (``TrainConfig.worlds``: scenario, seed,
seeds different from the evaluation worlds), render ``num_pairs`` view pairs with their pixel
correspondences (:mod:`.pairs`), then ``steps`` Adam steps on batches of ``batch`` pairs, each
view augmented independently (exposure, gamma, white balance, blur, noise). Loss per level:
InfoNCE over ``samples`` correspondences: the feature of a pixel of A must match B's feature at
the true point against local negatives (B shifted by ``neg_radii`` level pixels in 8
directions) and the other correspondences' points in B (those closer than ``min_neg_dist``
level pixels are masked), temperature ``tau``; the confidence heads learn by binary
cross-entropy whether that match wins (``conf_weight``).

Deterministic for a seed on one thread (``torch.use_deterministic_algorithms``).
"""
from __future__ import annotations

import logging
import math
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .pairs import Pair, PairConfig, make_pairs

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    worlds: tuple[tuple[str, int], ...] = (("small", 101), ("office", 102))  # (scenario, seed)
    world_frames: int = 12              # scout and robot frames of each training world
    num_pairs: int = 240                # rendered view pairs (split over the worlds)
    pairs: PairConfig = field(default_factory=PairConfig)
    steps: int = 650                    # Adam steps (~10 min on one loaded core)
    batch: int = 4                      # pairs per step
    lr: float = 2e-3                    # cosine decay to lr / 20
    weight_decay: float = 1e-5
    samples: int = 192                  # correspondences per pair and level
    neg_radii: tuple[float, ...] = (2.0, 4.0)  # local negatives, level pixels
    min_neg_dist: float = 1.5           # in-batch negatives closer than this are masked
    tau: float = 0.1                    # InfoNCE temperature
    conf_weight: float = 0.1            # weight of the confidence BCE
    gain: tuple[float, float] = (0.5, 1.6)    # photometric augmentation ranges
    gamma: tuple[float, float] = (0.7, 1.4)
    white_balance: float = 0.15               # per-channel gain in 1 +- this
    blur_sigma: tuple[float, float] = (0.0, 1.5)  # applied with probability 1/2
    noise_sigma: tuple[float, float] = (0.0, 0.03)
    log_every: int = 100


# --- augmentation and sampling ----------------------------------------------------------------

def _gaussian_blur(x, sigma: float):
    import torch
    from torch.nn import functional as F

    radius = max(1, int(math.ceil(3 * sigma)))
    t = torch.arange(-radius, radius + 1, dtype=torch.float32)
    g = torch.exp(-0.5 * (t / sigma) ** 2)
    g = g / g.sum()
    c = x.shape[1]
    x = F.pad(x, (radius, radius, radius, radius), mode="replicate")
    x = F.conv2d(x, g.view(1, 1, 1, -1).repeat(c, 1, 1, 1), groups=c)
    return F.conv2d(x, g.view(1, 1, -1, 1).repeat(c, 1, 1, 1), groups=c)


def _motion_blur(x, length: float, angle: float):
    """Blur (1, C, H, W) along a line of ``length`` pixels at ``angle`` (radians): the camera
    turning during the exposure."""
    import torch
    from torch.nn import functional as F

    radius = int(math.ceil(length / 2))
    t = torch.arange(-radius, radius + 1, dtype=torch.float32)
    yy, xx = torch.meshgrid(t, t, indexing="ij")
    along = xx * math.cos(angle) + yy * math.sin(angle)
    across = -xx * math.sin(angle) + yy * math.cos(angle)
    k = torch.clamp(1 - across.abs(), min=0) * (along.abs() <= length / 2).float()
    k = k / k.sum()
    c = x.shape[1]
    x = F.pad(x, (radius, radius, radius, radius), mode="replicate")
    return F.conv2d(x, k.view(1, 1, *k.shape).repeat(c, 1, 1, 1), groups=c)


def augment(rgb: np.ndarray, conf: TrainConfig, gen, motion_blur: tuple[float, float] | None = None):
    """rgb (H, W, 3) uint8 -> (1, 3, H, W) float32 tensor in [0, 1], photometrically augmented
    with draws from the torch Generator ``gen``; ``motion_blur`` (probability, longest length
    in pixels): also a linear motion blur (no draws at all when None)."""
    import torch

    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"augment: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")

    def u(lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(torch.rand(1, generator=gen))

    x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
    x = x.clamp(0, 1) ** u(*conf.gamma)
    wb = 1.0 + conf.white_balance * (2 * torch.rand(1, 3, 1, 1, generator=gen) - 1)
    x = x * u(*conf.gain) * wb
    if float(torch.rand(1, generator=gen)) < 0.5:
        x = _gaussian_blur(x, max(u(*conf.blur_sigma), 0.3))
    if motion_blur is not None and float(torch.rand(1, generator=gen)) < motion_blur[0]:
        x = _motion_blur(x, u(2.0, motion_blur[1]), u(0.0, math.pi))
    x = x + u(*conf.noise_sigma) * torch.randn(x.shape, generator=gen)
    return x.clamp(0, 1)


def to_level(uv, stride: int):
    """Full-resolution OpenCV pixels -> level pixels: ``(x + 0.5) / s - 0.5``."""
    return (uv + 0.5) / stride - 0.5


def sample_map(fmap, uv_level):
    """Bilinear samples of fmap (B, C, h, w) at uv_level (B, N, 2) level pixels -> (B, N, C);
    zeros outside the map."""
    import torch
    from torch.nn import functional as F

    h, w = fmap.shape[-2:]
    scale = torch.tensor([2.0 / w, 2.0 / h], dtype=uv_level.dtype)
    grid = (uv_level + 0.5) * scale - 1.0
    out = F.grid_sample(fmap, grid[:, :, None], mode="bilinear", padding_mode="zeros",
                        align_corners=False)
    return out[..., 0].permute(0, 2, 1)


def _ring_offsets(radii) -> "torch.Tensor":
    import torch

    angles = torch.arange(8, dtype=torch.float32) * (math.pi / 4)
    ring = torch.stack([torch.cos(angles), torch.sin(angles)], -1)
    return torch.cat([ring * r for r in radii])  # (8 * len(radii), 2)


def level_loss(fa, fb, ca, cb, pa, pb, stride: int, conf: TrainConfig):
    """InfoNCE + confidence BCE of one level. fa, fb (B, C, h, w) unit features, ca, cb
    (B, 1, h, w) confidences, pa, pb (B, N, 2) corresponding full-resolution pixels.
    Returns (loss, accuracy of the InfoNCE argmax)."""
    import torch
    from torch.nn import functional as F

    la, lb = to_level(pa, stride), to_level(pb, stride)
    qa = sample_map(fa, la)                                        # (B, N, C)
    pos = (qa * sample_map(fb, lb)).sum(-1, keepdim=True)         # (B, N, 1)
    offsets = _ring_offsets(conf.neg_radii)                       # (K, 2)
    b, n = la.shape[:2]
    shifted = (lb[:, :, None] + offsets).reshape(b, -1, 2)        # (B, N*K, 2)
    local = (qa[:, :, None] * sample_map(fb, shifted).reshape(b, n, len(offsets), -1)).sum(-1)
    fb_pts = sample_map(fb, lb)                                   # (B, N, C)
    batch = torch.einsum("bnc,bmc->bnm", qa, fb_pts)
    near = torch.cdist(lb, lb) < conf.min_neg_dist               # includes the diagonal
    batch = batch.masked_fill(near, -1e4)
    logits = torch.cat([pos, local, batch], -1) / conf.tau
    target = torch.zeros(b * n, dtype=torch.long)
    nce = F.cross_entropy(logits.reshape(b * n, -1), target)
    wins = (logits.argmax(-1) == 0).float().detach()              # (B, N)
    conf_a = sample_map(ca, la)[..., 0].clamp(1e-4, 1 - 1e-4)
    conf_b = sample_map(cb, lb)[..., 0].clamp(1e-4, 1 - 1e-4)
    bce = F.binary_cross_entropy(conf_a, wins) + F.binary_cross_entropy(conf_b, wins)
    return nce + conf.conf_weight * bce, float(wins.mean())


def _batch_points(pairs: list[Pair], n: int, gen):
    """(B, n, 2) float32 pixels in A and their matches in B, drawn among the valid pixels."""
    import torch

    pa, pb = [], []
    for p in pairs:
        ij = np.argwhere(p.valid)                                 # (M, 2) rows, cols
        pick = torch.randint(len(ij), (n,), generator=gen).numpy()
        rc = ij[pick]
        pa.append(np.stack([rc[:, 1], rc[:, 0]], -1).astype(np.float32))
        pb.append(p.uv_b[rc[:, 0], rc[:, 1]])
    return torch.from_numpy(np.stack(pa)), torch.from_numpy(np.stack(pb))


# --- the loop ---------------------------------------------------------------------------------

def make_training_worlds(out: Path, conf: TrainConfig) -> list[Path]:
    """Generate (or reuse, when already there) the training worlds under ``out``."""
    from cloudvision_vps.world import generate_world

    dirs = []
    for scenario, seed in conf.worlds:
        d = Path(out) / f"{scenario}-seed{seed}-f{conf.world_frames}"
        if not (d / "world.json").is_file():
            generate_world(scenario, d, seed=seed, scout_frames=conf.world_frames,
                           robot_frames=conf.world_frames, overwrite=True)
        dirs.append(d)
    return dirs


def onnx_state_dict(path: str | Path) -> dict:
    """The weights of an exported UNetLite ONNX file as a torch state dict (the exporter keeps
    the parameter names as initializer names)."""
    import onnx
    import torch
    from onnx import numpy_helper

    return {t.name: torch.from_numpy(numpy_helper.to_array(t).copy())
            for t in onnx.load(str(path)).graph.initializer}


def train_unet(pairs: list[Pair], conf: TrainConfig, seed: int, model_conf=None,
               init: dict | None = None, motion_blur: tuple[float, float] | None = None):
    """Train a UNetLite on ``pairs`` (from ``init``, a state dict, when given; with the motion
    blur augmentation of :func:`augment` when given); returns (model in eval mode, history
    list of dicts)."""
    import torch

    from .unet_lite import UNetLite, UNetLiteConfig

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = UNetLite(model_conf or UNetLiteConfig())
    if init is not None:
        model.load_state_dict(init, strict=True)
    opt = torch.optim.Adam(model.parameters(), lr=conf.lr, weight_decay=conf.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * k / max(conf.steps, 1))))
    strides = model.conf.strides
    history, start = [], time.perf_counter()
    model.train()
    for step in range(conf.steps):
        idx = torch.randint(len(pairs), (conf.batch,), generator=gen).tolist()
        batch = [pairs[i] for i in idx]
        xa = torch.cat([augment(p.rgb_a, conf, gen, motion_blur) for p in batch])
        xb = torch.cat([augment(p.rgb_b, conf, gen, motion_blur) for p in batch])
        pa, pb = _batch_points(batch, conf.samples, gen)
        outs = model(torch.cat([xa, xb]))
        nl = len(strides)
        loss, accs = 0.0, []
        for lvl, s in enumerate(strides):
            f, c = outs[lvl], outs[nl + lvl]
            b = len(batch)
            lv, acc = level_loss(f[:b], f[b:], c[:b], c[b:], pa, pb, s, conf)
            loss = loss + lv
            accs.append(acc)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % conf.log_every == 0 or step == conf.steps - 1:
            rec = {"step": step, "loss": float(loss.detach()), "acc": accs,
                   "elapsed_s": time.perf_counter() - start}
            history.append(rec)
            logger.info("step %d loss %.3f acc %s (%.0f s)", step, rec["loss"],
                        " ".join(f"{a:.2f}" for a in accs), rec["elapsed_s"])
    return model.eval(), history


@contextmanager
def _deterministic_one_thread():
    """torch on one thread with deterministic algorithms (a seed gives the same weights),
    restored afterwards."""
    import torch

    threads = torch.get_num_threads()
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(was_deterministic)


def train_cnn(seed: int = 0, conf: TrainConfig = TrainConfig(), work_dir: Path | None = None):
    """Worlds -> pairs -> trained model. Returns (model, info dict: timings, history)."""
    with _deterministic_one_thread(), tempfile.TemporaryDirectory(prefix="cv-train-") as tmp:
        root = Path(work_dir) if work_dir is not None else Path(tmp)
        t0 = time.perf_counter()
        worlds = make_training_worlds(root, conf)
        t1 = time.perf_counter()
        pairs = make_pairs(worlds, conf.num_pairs, seed, conf.pairs)
        t2 = time.perf_counter()
        model, history = train_unet(pairs, conf, seed)
        t3 = time.perf_counter()
    info = {"worlds_s": round(t1 - t0, 1), "pairs_s": round(t2 - t1, 1),
            "train_s": round(t3 - t2, 1), "history": history}
    logger.info("trained in %.0f s (worlds %.0f s, pairs %.0f s)", t3 - t0, t1 - t0, t2 - t1)
    return model, info


# --- fine-tuning on real posed RGB-D ----------------------------------------------------------

@dataclass(frozen=True)
class RealTuneConfig:
    """Fine-tune the synthetic CNN on real pairs (:mod:`.realpairs`) mixed with synthetic ones
    (so that it does not forget the rendered worlds)."""

    real_pairs: int = 240                     # cropped pairs of the real map frames
    holdout_frames: int = 40                  # last map frames kept out (feature-metrics --tum)
    synthetic_pairs: int = 120                # rendered pairs of TrainConfig.worlds (0: none)
    camera: str = ""                          # colour camera spec ("" = TUM freiburg1 published)
    # (probability per view, longest blur in pixels): real queries are blurred by the camera
    # turning at ~78 deg/s, the pairs the SIFT refinement keeps are the sharper ones
    motion_blur: tuple[float, float] | None = (0.5, 15.0)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=300, lr=2e-4, log_every=25))


def train_cnn_real(tum_dir: Path, init: Path, seed: int = 0,
                   conf: RealTuneConfig = RealTuneConfig(), work_dir: Path | None = None):
    """Real (+ synthetic) pairs -> ``init`` (a UNetLite ONNX file) fine-tuned. Returns (model,
    info dict: timings, pair counts, history). Deterministic for a seed on one thread."""
    from .realpairs import TUM_FR1_CAMERA, RealPairConfig, real_pairs, tum_map_frames

    with _deterministic_one_thread(), tempfile.TemporaryDirectory(prefix="cv-train-") as tmp:
        root = Path(work_dir) if work_dir is not None else Path(tmp)
        t0 = time.perf_counter()
        data = tum_map_frames(tum_dir, conf.camera or TUM_FR1_CAMERA)
        pc = RealPairConfig(crop_hw=conf.train.pairs.crop_hw)
        pairs = real_pairs(data, conf.real_pairs, seed, pc, (0, len(data) - conf.holdout_frames))
        n_real = len(pairs)
        t1 = time.perf_counter()
        if conf.synthetic_pairs:
            worlds = make_training_worlds(root, conf.train)
            pairs += make_pairs(worlds, conf.synthetic_pairs, seed + 1, conf.train.pairs)
        t2 = time.perf_counter()
        model, history = train_unet(pairs, conf.train, seed, init=onnx_state_dict(init),
                                    motion_blur=conf.motion_blur)
        t3 = time.perf_counter()
    info = {"real_pairs": n_real, "synthetic_pairs": len(pairs) - n_real,
            "real_frames": len(data), "real_pairs_s": round(t1 - t0, 1),
            "synthetic_pairs_s": round(t2 - t1, 1), "train_s": round(t3 - t2, 1),
            "history": history}
    logger.info("fine-tuned in %.0f s (%d real + %d synthetic pairs)", t3 - t0, n_real,
                len(pairs) - n_real)
    return model, info
