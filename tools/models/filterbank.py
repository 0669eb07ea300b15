"""The default dense feature model: a fixed Gaussian-derivative filter bank (no training).

Recipe, per image (all inside the ONNX graph):
1. log-opponent colour space: ``L = mean(log(rgb + eps))``, ``c1 = log R - log G``,
   ``c2 = (log R + log G) / 2 - log B``. A global gain becomes an offset, a gamma a scale;
2. per-image normalisation: subtract each channel's spatial mean, divide all by the std of L;
3. per level (stride s): area-downsample by s, then at each scale sigma (pixels of that level)
   the scale-normalised Gaussian derivatives of L (x, y, xx, xy, yy) and the smoothed value and
   first derivatives of c1, c2 (``chroma_weight``); edge-replicated borders;
4. local contrast normalisation by the Gaussian-blurred response energy, a constant
   ``flat_level`` channel (flat areas map to one vector instead of noise), L2 over channels;
5. confidence = E / (E + ``conf_energy``) with E the blurred gradient energy of L.

Derivatives remove offsets and the L2 norm removes scales, so features are invariant to global
exposure, gamma and white balance. Level pixel coordinates: ``x_l = (x + 0.5) / s - 0.5``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class FilterBankConfig:
    strides: tuple[int, ...] = (1, 4, 16)             # level strides, finest first
    sigmas: tuple[tuple[float, ...], ...] = ((1.0,), (1.0, 2.0), (1.0, 2.0))  # per level, px
    log_eps: float = 0.03        # offset in log(rgb + eps): limits noise gain in dark areas
    chroma_weight: float = 0.5   # weight of the colour-opponent channels against luminance
    flat_level: float = 0.15     # constant channel: the feature of textureless areas
    energy_eps: float = 1e-3     # added to the local energy before dividing by it
    integration: float = 2.0     # blur of energies = integration * smallest sigma of the level
    conf_energy: float = 0.02    # gradient energy that gives confidence 0.5

    def channels(self) -> list[int]:
        return [11 * len(s) + 1 for s in self.sigmas]


def gaussian_kernels(sigma: float) -> np.ndarray:
    """(3, k) float64 cross-correlation kernels: smoothing, first and second derivative."""
    radius = max(1, int(math.ceil(3.0 * sigma)))
    t = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (t / sigma) ** 2)
    g /= g.sum()
    d1 = t * g
    d1 /= np.sum(t * d1)                   # response to the ramp x is 1
    d2 = (t ** 2 - sigma ** 2) * g
    d2 -= d2.mean()                        # zero response to constants
    d2 /= np.sum(0.5 * t ** 2 * d2)        # response to x^2 / 2 is 1
    return np.stack([g, d1, d2])


class SeparableBank(nn.Module):
    """Six 2-D Gaussian derivatives (orders 00, 10, 01, 20, 11, 02) of each of 3 channels."""

    ORDERS = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))  # (order in x, order in y)

    def __init__(self, sigma: float):
        super().__init__()
        k = gaussian_kernels(sigma)
        self.radius = (k.shape[1] - 1) // 2
        horizontal = np.zeros((9, 1, 1, k.shape[1]))
        vertical = np.zeros((18, 3, k.shape[1], 1))
        for c in range(3):
            horizontal[3 * c:3 * c + 3, 0, 0, :] = k
            for j, (ox, oy) in enumerate(self.ORDERS):
                vertical[6 * c + j, ox, :, 0] = k[oy] * sigma ** (ox + oy)  # scale-normalised
        self.register_buffer("horizontal", torch.tensor(horizontal, dtype=torch.float32))
        self.register_buffer("vertical", torch.tensor(vertical, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r = self.radius
        x = F.pad(x, (r, r, r, r), mode="replicate")
        x = F.conv2d(x, self.horizontal, groups=3)
        return F.conv2d(x, self.vertical, groups=3)


class GaussianBlur(nn.Module):
    """Separable Gaussian blur of a 1-channel map with replicated borders."""

    def __init__(self, sigma: float):
        super().__init__()
        g = gaussian_kernels(sigma)[0]
        self.radius = (len(g) - 1) // 2
        self.register_buffer("kx", torch.tensor(g, dtype=torch.float32).view(1, 1, 1, -1))
        self.register_buffer("ky", torch.tensor(g, dtype=torch.float32).view(1, 1, -1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r = self.radius
        x = F.pad(x, (r, r, r, r), mode="replicate")
        return F.conv2d(F.conv2d(x, self.kx), self.ky)


def _selection(chroma_weight: float) -> np.ndarray:
    """(11, 18) matrix picking L: 10 01 20 11 02 and c1, c2: 00 10 01 from SeparableBank."""
    rows = []
    for j in (1, 2, 3, 4, 5):
        rows.append((j, 1.0))
    for c in (1, 2):
        for j in (0, 1, 2):
            rows.append((6 * c + j, chroma_weight))
    m = np.zeros((len(rows), 18))
    for i, (j, w) in enumerate(rows):
        m[i, j] = w
    return m


class FilterBankLevel(nn.Module):
    """Features (1, 11 * len(sigmas) + 1, h, w) and confidence (1, 1, h, w) of one level."""

    def __init__(self, sigmas: tuple[float, ...], conf: FilterBankConfig):
        super().__init__()
        self.banks = nn.ModuleList(SeparableBank(s) for s in sigmas)
        select = torch.tensor(_selection(conf.chroma_weight), dtype=torch.float32)
        self.register_buffer("select", select.view(11, 18, 1, 1))
        self.blur = GaussianBlur(conf.integration * min(sigmas))
        self.flat_level = conf.flat_level
        self.energy_eps = conf.energy_eps
        self.conf_energy = conf.conf_energy

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        responses = [F.conv2d(bank(x), self.select) for bank in self.banks]
        r = torch.cat(responses, dim=1)
        energy = self.blur((r * r).sum(dim=1, keepdim=True))
        f = r / torch.sqrt(energy + self.energy_eps)
        flat = torch.full_like(energy, self.flat_level)
        f = F.normalize(torch.cat([f, flat], dim=1), dim=1, eps=1e-12)
        grad = responses[0][:, 0:2]  # L_x, L_y at the smallest sigma
        g2 = self.blur((grad * grad).sum(dim=1, keepdim=True))
        confidence = g2 / (g2 + self.conf_energy)
        return f, confidence


class DenseFilterBank(nn.Module):
    """image (1, 3, H, W) RGB [0, 1] -> [features_0.., confidence_0..], level 0 finest."""

    def __init__(self, conf: FilterBankConfig = FilterBankConfig()):
        super().__init__()
        if len(conf.strides) != len(conf.sigmas) or len(conf.strides) < 2:
            raise ValueError("FilterBankConfig: need >= 2 levels and one sigma list per stride")
        self.conf = conf
        self.levels = nn.ModuleList(FilterBankLevel(s, conf) for s in conf.sigmas)
        opponent = np.array([[1 / 3, 1 / 3, 1 / 3], [1, -1, 0], [0.5, 0.5, -1]])
        self.register_buffer("opponent", torch.tensor(opponent, dtype=torch.float32).view(3, 3, 1, 1))

    def normalised(self, image: torch.Tensor) -> torch.Tensor:
        """(1, 3, H, W) log-opponent channels, zero mean, divided by the std of L."""
        x = torch.log(image.clamp(0.0, 1.0) + self.conf.log_eps)
        x = F.conv2d(x, self.opponent)
        x = x - x.mean(dim=(2, 3), keepdim=True)
        std = torch.sqrt((x[:, 0:1] ** 2).mean(dim=(2, 3), keepdim=True) + 1e-6)
        return x / std

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        x = self.normalised(image)
        features, confidences = [], []
        for stride, level in zip(self.conf.strides, self.levels):
            xs = F.avg_pool2d(x, stride) if stride > 1 else x
            f, c = level(xs)
            features.append(f)
            confidences.append(c)
        return features + confidences
