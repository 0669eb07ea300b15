"""hloc's NetVLAD MATLAB struct (``Pitts30K_struct.mat``) -> global-descriptor ONNX model.

Mirrors ``hloc/extractors/netvlad.py`` (cvg/Hierarchical-Localization): VGG16 up to conv5_3
(no ReLU, no pool), per-pixel L2, NetVLAD (K x D soft assignment without bias, centres stored
negated, intra-normalisation, L2), PCA-whitening linear and L2. Inside the ONNX graph the input
RGB [0, 1] is scaled to [0, 255] and the stored mean colour subtracted. Layer indices as hloc:
``net.layers[0:29]`` the VGG layers, ``[30]`` NetVLAD, ``[33]`` whitening. Channel widths, K and
D are read from the arrays (the official file has D = 512, K = 64, 32768 -> 4096).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from .netvlad import GlobalHead
from .vgg import vgg_layers

NUM_BACKBONE_LAYERS = 29   # VGG16 features without the last ReLU + MaxPool (ends at conv5_3)
NETVLAD_LAYER = 30
WHITEN_LAYER = 33


class NetVLADVGG16(nn.Module):
    """image (1, 3, H, W) RGB [0, 1] -> descriptor (1, D_out)."""

    def __init__(self, widths: list[int], num_clusters: int, whiten_dim: int | None,
                 mean_rgb: np.ndarray):
        super().__init__()
        self.backbone = nn.Sequential(*vgg_layers("vgg16", widths)[:NUM_BACKBONE_LAYERS])
        self.head = GlobalHead(widths[-1], num_clusters, whiten_dim, score_bias=False)
        mean = torch.tensor(np.asarray(mean_rgb, np.float32)).view(1, 3, 1, 1)
        self.register_buffer("mean", mean, persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = torch.clamp(image * 255.0, 0.0, 255.0) - self.mean
        return self.head(self.backbone(x))


def _weights(layer, index: int, path: Path) -> list[np.ndarray]:
    """The two arrays of a MATLAB layer's ``weights`` cell (``{W, b}`` or ``{assign, centres}``)."""
    w = getattr(layer, "weights", None)
    is_cell = isinstance(w, (list, tuple)) or (isinstance(w, np.ndarray) and w.dtype == object)
    items = list(w) if is_cell else []
    if len(items) != 2:
        raise ValueError(f"{path}: net.layers[{index}].weights should hold 2 arrays")
    return items


def _mean_colour(net, path: Path) -> np.ndarray:
    try:
        avg = np.asarray(net.meta.normalization.averageImage, np.float64)
    except AttributeError as exc:
        raise ValueError(f"{path}: no net.meta.normalization.averageImage") from exc
    if avg.shape[-1] != 3:
        raise ValueError(f"{path}: averageImage has shape {avg.shape}, expected (..., 3)")
    return avg.reshape(-1, 3)[0]  # hloc: averageImage[0, 0]


def load_netvlad_mat(mat_path: str | Path, whiten: bool = True) -> NetVLADVGG16:
    """Build the torch model from hloc's MATLAB struct (scipy.io.loadmat), eval mode."""
    from scipy.io import loadmat

    path = Path(mat_path)
    try:
        mat = loadmat(str(path), struct_as_record=False, squeeze_me=True)
    except Exception as exc:  # scipy raises ValueError/TypeError/... on bad files
        raise ValueError(f"{path}: not a readable MATLAB file ({exc})") from exc
    if "net" not in mat:
        raise ValueError(f"{path}: no 'net' struct")
    layers = list(np.atleast_1d(mat["net"].layers))
    needed = WHITEN_LAYER + 1 if whiten else NETVLAD_LAYER + 1
    if len(layers) < needed:
        raise ValueError(f"{path}: net.layers has {len(layers)} layers, expected >= {needed}")

    template = vgg_layers("vgg16")[:NUM_BACKBONE_LAYERS]
    convs = []
    for i, module in enumerate(template):
        if isinstance(module, nn.Conv2d):
            kind = getattr(layers[i], "type", "conv")
            if kind != "conv":
                raise ValueError(f"{path}: net.layers[{i}] is {kind!r}, expected a conv layer")
            w, b = _weights(layers[i], i, path)
            w, b = np.asarray(w, np.float32), np.asarray(b, np.float32).reshape(-1)
            if w.ndim != 4 or w.shape[3] != b.shape[0]:
                raise ValueError(f"{path}: net.layers[{i}] weights {w.shape}, bias {b.shape}")
            convs.append((w, b))
    score_w, neg_centers = (np.asarray(a, np.float32)
                            for a in _weights(layers[NETVLAD_LAYER], NETVLAD_LAYER, path))
    if score_w.ndim != 2 or score_w.shape != neg_centers.shape:
        raise ValueError(f"{path}: NetVLAD weights {score_w.shape} / {neg_centers.shape}, "
                         "expected two D x K arrays")
    dim, k = score_w.shape
    if dim != convs[-1][0].shape[3]:
        raise ValueError(f"{path}: NetVLAD D = {dim} but conv5_3 has {convs[-1][0].shape[3]}")
    wpca = None
    if whiten:
        w, b = _weights(layers[WHITEN_LAYER], WHITEN_LAYER, path)
        w = np.asarray(w, np.float32).squeeze()            # IN x OUT
        b = np.asarray(b, np.float32).reshape(-1)          # OUT
        if w.ndim != 2 or w.shape[0] != dim * k or w.shape[1] != b.shape[0]:
            raise ValueError(f"{path}: whitening weights {w.shape}, expected ({dim * k}, OUT)")
        wpca = (w, b)

    model = NetVLADVGG16([w.shape[3] for w, _ in convs], k, wpca[0].shape[1] if wpca else None,
                         _mean_colour(mat["net"], path))
    with torch.no_grad():
        conv_modules = [m for m in model.backbone if isinstance(m, nn.Conv2d)]
        for module, (w, b) in zip(conv_modules, convs):
            if module.in_channels != w.shape[2]:
                raise ValueError(f"{path}: conv input width {w.shape[2]} != {module.in_channels}")
            module.weight.copy_(torch.from_numpy(w).permute(3, 2, 0, 1))  # S S IN OUT -> OUT IN S S
            module.bias.copy_(torch.from_numpy(b))
        model.head.netvlad.score_proj.weight.copy_(torch.from_numpy(score_w).T.unsqueeze(-1))
        model.head.netvlad.centers.copy_(-torch.from_numpy(neg_centers))
        if wpca is not None:
            model.head.whiten.weight.copy_(torch.from_numpy(wpca[0]).T)
            model.head.whiten.bias.copy_(torch.from_numpy(wpca[1]))
    return model.eval()


def convert_netvlad(mat_path: str | Path, out: str | Path, whiten: bool = True) -> Path:
    """Convert hloc's NetVLAD .mat to a global-descriptor ONNX model at ``out``."""
    from .export import export_onnx

    model = load_netvlad_mat(mat_path, whiten)
    head = model.head
    metadata = {
        "kind": "global_descriptor",
        "name": "netvlad",
        "architecture": "netvlad_vgg16",
        "descriptor_dim": head.whiten.out_features if head.whiten is not None
        else head.netvlad.output_dim,
        "num_clusters": head.netvlad.centers.shape[1],
        "feature_stride": 16,
        "recommended_input": "longest side <= 1024 px (hloc: 1024)",
        "source": f"cloudvision models convert-netvlad {Path(mat_path).name}",
    }
    return export_onnx(model, out, ["descriptor"], metadata)
