"""PixLoc's feature extractor (UNet over a VGG encoder) and its checkpoint -> ONNX converter.

Mirrors ``pixloc/pixlib/models/unet.py`` (cvg/pixloc) module for module, so the ``extractor.*``
entries of a PixLoc ``checkpoint_best.tar`` load with strict key matching. The ONNX graph adds
the ImageNet normalisation in front and the per-pixel L2 normalisation PixLoc's refiner applies
(``normalize_features``); confidence = sigmoid(-u) as in PixLoc.
"""
from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from .vgg import vgg_layers

logger = logging.getLogger(__name__)

# PixLoc's released models (train_pixloc_megadepth.yaml / _cmu.yaml); checkpoint confs override.
DEFAULT_CONF = {
    "encoder": "vgg19",
    "num_downsample": 4,
    "decoder": [64, 64, 64, 32],
    "decoder_norm": "nn.BatchNorm2d",
    "output_scales": [0, 2, 4],
    "output_dim": [32, 128, 128],
    "do_average_pooling": False,
    "compute_uncertainty": True,
}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class DecoderBlock(nn.Module):
    def __init__(self, previous: int, skip: int, out: int, batch_norm: bool = True):
        super().__init__()
        self.upsample = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        layers: list[nn.Module] = [nn.Conv2d(previous + skip, out, kernel_size=3, padding=1,
                                             bias=not batch_norm)]
        if batch_norm:
            layers.append(nn.BatchNorm2d(out))
        layers.append(nn.ReLU(inplace=True))
        self.layers = nn.Sequential(*layers)

    def forward(self, previous: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        upsampled = self.upsample(previous)
        hu, wu = upsampled.shape[2], upsampled.shape[3]
        return self.layers(torch.cat([upsampled, skip[:, :, :hu, :wu]], dim=1))


class AdaptationBlock(nn.Sequential):
    def __init__(self, inp: int, out: int):
        super().__init__(nn.Conv2d(inp, out, kernel_size=1, padding=0, bias=True))


class PixLocUNet(nn.Module):
    """image (1, 3, H, W) RGB [0, 1] -> [features_0.., confidence_0..] (fine to coarse)."""

    def __init__(self, conf: dict | None = None, vgg_widths: list[int] | None = None):
        super().__init__()
        conf = {**DEFAULT_CONF, **(conf or {})}
        unknown = set(conf) - set(DEFAULT_CONF) - {"name", "checkpointed",
                                                   "freeze_batch_normalization", "trainable"}
        if unknown:
            logger.warning("ignoring unknown PixLoc extractor keys: %s", sorted(unknown))
        if not str(conf["encoder"]).startswith("vgg"):
            raise ValueError(f"PixLoc encoder {conf['encoder']!r} not supported (only VGG)")
        if conf["decoder_norm"] not in ("nn.BatchNorm2d", None, ""):
            raise ValueError(f"PixLoc decoder_norm {conf['decoder_norm']!r} not supported")
        self.conf = conf
        self.scales = [2 ** s for s in conf["output_scales"]]

        # Encoder: VGG split at its max-pools, the pool starting the next block (as in PixLoc).
        skip_dims, previous_dim, blocks = [], None, [[]]
        for layer in vgg_layers(conf["encoder"], vgg_widths):
            if isinstance(layer, nn.Conv2d):
                previous_dim = layer.out_channels
            elif isinstance(layer, nn.MaxPool2d):
                skip_dims.append(previous_dim)
                if conf["num_downsample"] + 1 == len(blocks):
                    break
                blocks.append([])
                if conf["do_average_pooling"]:
                    layer = nn.AvgPool2d(kernel_size=2, stride=2, count_include_pad=False)
            blocks[-1].append(layer)
        self.encoder = nn.ModuleList(nn.Sequential(*b) for b in blocks)

        batch_norm = bool(conf["decoder_norm"])
        decoder, previous = [], skip_dims[-1]
        if len(conf["decoder"]) != len(skip_dims) - 1:
            raise ValueError(f"PixLoc decoder needs {len(skip_dims) - 1} entries")
        for out, skip in zip(conf["decoder"], skip_dims[:-1][::-1]):
            decoder.append(DecoderBlock(previous, skip, out, batch_norm))
            previous = out
        self.decoder = nn.ModuleList(decoder)

        dims = conf["output_dim"]
        adaptation, uncertainty = [], []
        for idx, i in enumerate(conf["output_scales"]):
            inp = skip_dims[i] if i == len(self.encoder) - 1 else conf["decoder"][-1 - i]
            adaptation.append(AdaptationBlock(inp, dims if isinstance(dims, int) else dims[idx]))
            uncertainty.append(AdaptationBlock(inp, 1))
        self.adaptation = nn.ModuleList(adaptation)
        if conf["compute_uncertainty"]:
            self.uncertainty = nn.ModuleList(uncertainty)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def channels(self) -> list[int]:
        return [block[0].out_channels for block in self.adaptation]

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        features = (image - self.mean) / self.std
        skips = []
        for block in self.encoder:
            features = block(features)
            skips.append(features)
        pre = [skips[-1]]
        for block, skip in zip(self.decoder, skips[:-1][::-1]):
            pre.append(block(pre[-1], skip))
        pre = pre[::-1]  # fine to coarse
        scales = self.conf["output_scales"]
        outs = [F.normalize(adapt(pre[i]), dim=1) for adapt, i in zip(self.adaptation, scales)]
        if self.conf["compute_uncertainty"]:
            confs = [torch.sigmoid(-u(pre[i])) for u, i in zip(self.uncertainty, scales)]
        else:  # a checkpoint without uncertainty heads: uniform confidence
            confs = [torch.ones_like(o[:, :1]) for o in outs]
        return outs + confs


class PaddedPixLoc(nn.Module):
    """PixLocUNet on inputs of any size: replicate-pads to a multiple of 16, crops the outputs.

    Level l then covers the input exactly: (ceil(H / s_l), ceil(W / s_l)) pixels with
    ``x_l = (x + 0.5) / s_l - 0.5``. On sizes that are multiples of 16 it is PixLoc unchanged.
    """

    def __init__(self, unet: PixLocUNet):
        super().__init__()
        self.unet = unet
        self.multiple = 2 ** unet.conf["num_downsample"]

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        h, w = image.shape[2], image.shape[3]
        m = self.multiple
        image = F.pad(image, (0, (m - w % m) % m, 0, (m - h % m) % m), mode="replicate")
        outs = self.unet(image)
        scales = self.unet.scales * 2
        return [o[:, :, :(h + s - 1) // s, :(w + s - 1) // s] for o, s in zip(outs, scales)]


def extractor_conf(checkpoint_conf: dict) -> dict:
    """The extractor part of a PixLoc training conf (full conf, model conf or extractor conf)."""
    conf = checkpoint_conf
    for key in ("model", "extractor"):
        if isinstance(conf, dict) and isinstance(conf.get(key), dict):
            conf = conf[key]
    if conf.get("name", "unet") != "unet":
        raise ValueError(f"PixLoc extractor {conf.get('name')!r} not supported (only unet)")
    return {k: v for k, v in conf.items() if k in DEFAULT_CONF}


def load_pixloc(checkpoint: str | Path) -> PixLocUNet:
    """The PixLoc extractor of ``checkpoint`` (a torch pickle {'conf', 'model'}), eval mode."""
    path = Path(checkpoint)
    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several unrelated types on bad files
        raise ValueError(f"{path}: not a readable torch checkpoint ({exc})") from exc
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise ValueError(f"{path}: expected a dict with 'conf' and 'model' (state_dict)")
    state = {k[len("extractor."):]: v for k, v in ckpt["model"].items()
             if k.startswith("extractor.")}
    if not state:
        raise ValueError(f"{path}: the state_dict holds no 'extractor.*' parameters")
    model = PixLocUNet(extractor_conf(ckpt.get("conf") or {}))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path}: parameters do not match PixLoc's UNet: {exc}") from exc
    return model.eval()


def convert_pixloc(checkpoint: str | Path, out: str | Path) -> Path:
    """Convert a PixLoc checkpoint to a dense-features ONNX model at ``out``."""
    from .build import PIXEL_CONVENTION
    from .export import dense_output_names, export_onnx

    model = load_pixloc(checkpoint)
    metadata = {
        "kind": "dense_features",
        "name": "pixloc",
        "architecture": f"pixloc_unet_{model.conf['encoder']}",
        "strides": model.scales,
        "channels": model.channels(),
        "pixel_convention": PIXEL_CONVENTION,
        "recommended_input": "640x480 (any size; padded to a multiple of 16 inside)",
        "source": f"cloudvision models convert-pixloc {Path(checkpoint).name}",
    }
    return export_onnx(PaddedPixLoc(model), out, dense_output_names(len(model.scales)), metadata)
