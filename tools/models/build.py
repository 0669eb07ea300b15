"""``cloudvision models build``: regenerate the shipped default models deterministically.

* dense_features/filterbank: the fixed filter bank of :mod:`.filterbank` (no data, no training);
* dense_features/default = dense_features/cnn (``--train``): the UNet-lite CNN of
  :mod:`.unet_lite` trained from scratch by :mod:`.train` on rendered view pairs of synthetic
  worlds (seeded, one thread);
* dense_features/cnn_real (``--real-tum DIR``): that CNN fine-tuned on real view pairs of a TUM
  RGB-D recording's map frames (:mod:`.realpairs`) mixed with rendered pairs;
* global_descriptor/default: NetVLAD over filter-bank features at stride 8; centroids by k-means
  and PCA-whitening fitted on augmented crops of scikit-image's bundled pictures (offline,
  determined by the seed).
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cloudvision_vps.server.engine.registry import MODELS, WEIGHTS_DIR

logger = logging.getLogger(__name__)

PIXEL_CONVENTION = "x_level = (x + 0.5) / stride - 0.5 (OpenCV pixel centres, area downsampling)"


@dataclass(frozen=True)
class GlobalBuildConfig:
    stride: int = 8                        # local features at 1/8 of the input resolution
    sigmas: tuple[float, ...] = (1.0, 2.0)
    num_clusters: int = 32
    whiten_dim: int = 256
    num_images: int = 640                  # augmented crops for k-means and PCA
    image_hw: tuple[int, int] = (120, 160)
    samples_per_image: int = 100           # local features per crop fed to k-means
    kmeans_iterations: int = 30


def build_dense(out_dir: Path) -> Path:
    """Export the dense filter bank to ``out_dir``; returns the file path."""
    from .export import dense_output_names, export_onnx
    from .filterbank import DenseFilterBank, FilterBankConfig

    conf = FilterBankConfig()
    model = DenseFilterBank(conf)
    metadata = {
        "kind": "dense_features",
        "name": "default",
        "architecture": "gaussian_derivative_filterbank_v1",
        "strides": list(conf.strides),
        "channels": conf.channels(),
        "pixel_convention": PIXEL_CONVENTION,
        "recommended_input": "640x480 (any size >= 64x64)",
        "source": "cloudvision models build (fixed filters, no training)",
        "config": repr(asdict(conf)),
    }
    return export_onnx(model, out_dir / MODELS["dense_features"]["filterbank"],
                       dense_output_names(len(conf.strides)), metadata)


def _cnn_metadata(name: str, model, seed: int) -> dict:
    """The ONNX metadata every UNet-lite export carries (in this key order)."""
    return {"kind": "dense_features", "name": name, "architecture": "unet_lite_v1",
            "strides": list(model.conf.strides), "channels": list(model.conf.out_channels),
            "pixel_convention": PIXEL_CONVENTION,
            "recommended_input": "640x480 (any size >= 64x64)", "seed": seed}


def build_cnn(out_dir: Path, seed: int, conf=None, work_dir: Path | None = None) -> Path:
    """Train the UNet-lite dense CNN (:mod:`.train`) and export it as the registry's ``cnn``."""
    from .export import dense_output_names, export_onnx
    from .train import TrainConfig, train_cnn

    conf = conf or TrainConfig()
    model, info = train_cnn(seed, conf, work_dir)
    last = info["history"][-1] if info["history"] else {}
    metadata = {
        **_cnn_metadata("cnn", model, seed),
        "source": f"cloudvision models build --train --seed {seed} (InfoNCE on rendered view "
                  "pairs of synthetic worlds, CPU, one thread)",
        # deterministic values only (no timings), so that a rebuild gives the same file
        "training": json.dumps({"steps": conf.steps, "final_loss": last.get("loss"),
                                "final_acc": last.get("acc")}),
        "config": repr(asdict(conf)),
        "model_config": repr(asdict(model.conf)),
    }
    return export_onnx(model, out_dir / MODELS["dense_features"]["cnn"],
                       dense_output_names(len(model.conf.strides)), metadata)


def build_cnn_real(out_dir: Path, seed: int, tum_dir: Path, init: Path | None = None,
                   conf=None, work_dir: Path | None = None) -> Path:
    """Fine-tune the dense CNN ``init`` (default: the ``cnn`` in ``out_dir`` when there, else
    the shipped one) on real pairs of a TUM RGB-D folder's map frames mixed with synthetic
    pairs (:func:`.train.train_cnn_real`); export it as the registry's ``cnn_real``."""
    from .export import dense_output_names, export_onnx
    from .train import RealTuneConfig, train_cnn_real

    conf = conf or RealTuneConfig()
    if init is None:
        local = Path(out_dir) / MODELS["dense_features"]["cnn"]
        init = local if local.is_file() else WEIGHTS_DIR / MODELS["dense_features"]["cnn"]
    model, info = train_cnn_real(Path(tum_dir), Path(init), seed, conf, work_dir)
    last = info["history"][-1] if info["history"] else {}
    metadata = {
        **_cnn_metadata("cnn_real", model, seed),
        "source": f"cloudvision models build --only-real --real-tum {Path(tum_dir).name} "
                  f"--seed {seed} (the cnn fine-tuned with InfoNCE on real view pairs of the "
                  "recording's map frames, from depth + poses, mixed with rendered pairs; CPU, "
                  "one thread)",
        "init_sha256": _sha256(Path(init)),
        "training": json.dumps({"steps": conf.train.steps, "final_loss": last.get("loss"),
                                "final_acc": last.get("acc"), "real_pairs": info["real_pairs"],
                                "synthetic_pairs": info["synthetic_pairs"],
                                "real_frames": info["real_frames"]}),
        "config": repr(asdict(conf)),
        "model_config": repr(asdict(model.conf)),
    }
    return export_onnx(model, out_dir / MODELS["dense_features"]["cnn_real"],
                       dense_output_names(len(model.conf.strides)), metadata)


def _sha256(path: Path) -> str:
    from cloudvision_vps.mapstore.format.atomic import file_sha256

    return file_sha256(path)


def _local_features(backbone, images: np.ndarray, batch: int = 64) -> np.ndarray:
    """(N, C, h, w) float64 local features of float32 ``images``, computed in float64."""
    import copy

    import torch

    backbone = copy.deepcopy(backbone).double()
    chunks = []
    with torch.no_grad():
        for i in range(0, len(images), batch):
            chunks.append(backbone(torch.from_numpy(images[i:i + batch]).double()).numpy())
    return np.concatenate(chunks)


def build_global(out_dir: Path, seed: int, conf: GlobalBuildConfig = GlobalBuildConfig()) -> Path:
    """Fit and export the default NetVLAD model to ``out_dir``; returns the file path."""
    import torch

    from .export import export_onnx
    from .images import augmented_crops
    from .kmeans import assignment_sharpness, kmeans, pca_whitening
    from .netvlad import FilterBankLocal, GlobalDescriptorModel, GlobalHead

    rng = np.random.default_rng(seed)
    backbone = FilterBankLocal(conf.stride, conf.sigmas).eval()
    images = augmented_crops(conf.num_images, conf.image_hw, seed)
    # The fit runs in float64 from 8-bit images, so that the exported float32 weights come out
    # the same on any CPU (float32 convolutions differ in their last bits between SIMD builds).
    feats = _local_features(backbone, images)                     # (N, C, h, w), unit norm
    n, c = feats.shape[:2]
    flat = feats.reshape(n, c, -1).transpose(0, 2, 1)             # (N, hw, C)
    pick = np.stack([rng.choice(flat.shape[1], conf.samples_per_image, replace=False)
                     for _ in range(n)])
    samples = np.take_along_axis(flat, pick[..., None], axis=1).reshape(-1, c)
    centers = kmeans(samples, conf.num_clusters, seed, conf.kmeans_iterations)   # (K, C)
    alpha = assignment_sharpness(samples, centers)
    logger.info("k-means: %d samples, K=%d, alpha=%.2f", len(samples), conf.num_clusters, alpha)

    head = GlobalHead(c, conf.num_clusters, whiten_dim=None, score_bias=True).double()
    with torch.no_grad():
        head.netvlad.score_proj.weight.copy_(torch.tensor(2 * alpha * centers[:, :, None]))
        head.netvlad.score_proj.bias.copy_(torch.tensor(-alpha * np.sum(centers ** 2, 1)))
        head.netvlad.centers.copy_(torch.tensor(centers.T))
        vlad = head(torch.from_numpy(feats)).numpy()                              # (N, C*K)
    weight, bias = pca_whitening(vlad, conf.whiten_dim)
    head = head.float()  # exported in float32: the float64 fit rounds to the same weights
    whitened = GlobalHead(c, conf.num_clusters, whiten_dim=conf.whiten_dim, score_bias=True)
    whitened.netvlad.load_state_dict(head.netvlad.state_dict())
    with torch.no_grad():
        whitened.whiten.weight.copy_(torch.tensor(weight))
        whitened.whiten.bias.copy_(torch.tensor(bias))
    model = GlobalDescriptorModel(backbone, whitened)
    metadata = {
        "kind": "global_descriptor",
        "name": "default",
        "architecture": "netvlad_over_filterbank_v1",
        "descriptor_dim": conf.whiten_dim,
        "num_clusters": conf.num_clusters,
        "feature_stride": conf.stride,
        "seed": seed,
        "recommended_input": "640x480 (any size >= 64x64)",
        "source": "cloudvision models build (k-means + PCA on augmented scikit-image crops)",
        "config": repr(asdict(conf)),
    }
    return export_onnx(model, out_dir / MODELS["global_descriptor"]["default"], ["descriptor"],
                       metadata)


def build_all(out_dir: str | Path | None = None, seed: int = 0, train: bool = False,
              only_trained: bool = False, real_tum: str | Path | None = None,
              only_real: bool = False) -> list[Path]:
    """Build every shipped model into ``out_dir`` (default: the package's weights folder).

    ``train``: also train the dense CNN (about 10-15 min on one core); ``only_trained``: only it.
    ``real_tum`` (a TUM RGB-D protocol folder): also fine-tune it on that recording's map
    frames into ``cnn_real`` (:func:`build_cnn_real`); ``only_real``: only that one.
    """
    import torch

    out = Path(out_dir) if out_dir is not None else WEIGHTS_DIR
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # bit-stable results regardless of the machine's core count
    try:
        start = time.perf_counter()
        if only_real and real_tum is None:
            raise ValueError("build_all: only_real needs real_tum")
        paths = [] if only_trained or only_real else [build_dense(out), build_global(out, seed)]
        if (train or only_trained) and not only_real:
            paths.append(build_cnn(out, seed))
        if real_tum is not None:
            paths.append(build_cnn_real(out, seed, Path(real_tum)))
        logger.info("built %d models in %.1f s", len(paths), time.perf_counter() - start)
    finally:
        torch.set_num_threads(threads)
    return paths
