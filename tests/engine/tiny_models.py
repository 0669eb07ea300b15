"""Tiny ONNX models honouring the engine's model contracts, exported with torch for tests."""
from __future__ import annotations

import json
from pathlib import Path


def _torch():
    import torch
    from torch import nn
    from torch.nn import functional as F

    return torch, nn, F


def export_dense(path: Path, strides=(1, 2, 4), outputs_ok: bool = True) -> Path:
    """Per stride: area downsample, fixed blur + Sobel filters of RGB, L2 over channels;
    confidence = gradient energy / (energy + 0.01)."""
    torch, nn, F = _torch()

    class Dense(nn.Module):
        def __init__(self):
            super().__init__()
            g = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0])
            g = (g[:, None] * g[None]) / 256.0
            sx = torch.tensor([[-1.0, 0, 1], [-2, 0, 2], [-1, 0, 1]]) / 8.0
            k = torch.zeros(9, 3, 5, 5)
            for c in range(3):
                k[c, c] = g
                k[3 + c, c, 1:4, 1:4] = sx
                k[6 + c, c, 1:4, 1:4] = sx.T
            self.register_buffer("k", k)

        def forward(self, image):
            feats, confs = [], []
            for s in strides:
                x = F.avg_pool2d(image, s) if s > 1 else image
                x = F.pad(x, (2, 2, 2, 2), mode="replicate")
                f = F.conv2d(x, self.k)
                f = torch.cat([f[:, :3] - 0.5, 4 * f[:, 3:]], 1)
                e = (f[:, 3:] ** 2).sum(1, keepdim=True)
                feats.append(f / torch.sqrt((f ** 2).sum(1, keepdim=True) + 1e-8))
                confs.append(e / (e + 0.01))
            return tuple(feats + confs)

    n = len(strides)
    names = [f"features_{i}" for i in range(n)] + [f"confidence_{i}" for i in range(n)]
    if not outputs_ok:
        names[0] = "feats0"
    dyn = {"image": {2: "h", 3: "w"}} | {k: {2: f"{k}_h", 3: f"{k}_w"} for k in names}
    torch.onnx.export(Dense(), torch.rand(1, 3, 64, 96), str(path), input_names=["image"],
                      output_names=names, dynamic_axes=dyn, dynamo=False, opset_version=17)
    _set_meta(path, {"kind": "dense_features", "strides": json.dumps(list(strides))})
    return path


def export_global(path: Path) -> Path:
    """Blurred colour layout on a 6 x 8 grid, mean-removed, L2-normalised (D = 144)."""
    torch, nn, F = _torch()

    class Glob(nn.Module):
        def forward(self, image):
            x = F.avg_pool2d(image, 4)
            x = F.interpolate(x, size=(6, 8), mode="bilinear", align_corners=False)
            x = x - x.mean(dim=(2, 3), keepdim=True)
            d = x.reshape(1, -1)
            return d / torch.sqrt((d ** 2).sum(1, keepdim=True) + 1e-12)

    torch.onnx.export(Glob(), torch.rand(1, 3, 64, 96), str(path), input_names=["image"],
                      output_names=["descriptor"], dynamic_axes={"image": {2: "h", 3: "w"}},
                      dynamo=False, opset_version=17)
    _set_meta(path, {"kind": "global_descriptor"})
    return path


def _set_meta(path: Path, meta: dict) -> None:
    import onnx

    m = onnx.load(str(path))
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.save(m, str(path))
