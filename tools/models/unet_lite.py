"""A small UNet-like dense feature CNN (the trained alternative to the filter bank).

image (1, 3, H, W) RGB [0, 1] -> features_0..2 (1, C_l, H_l, W_l) L2-normalised over channels
and confidence_0..2 (1, 1, H_l, W_l) = sigmoid, levels at strides (1, 4, 16), finest first.
Level sizes are ``floor(H / s)`` like the filter bank's area downsampling (the stride-2
convolutions give ``ceil``; the extra border row/column is cut); pixel convention as the filter
bank (``x_l = (x + 0.5) / s - 0.5``).

Inside the graph: log(rgb + eps) with each channel's spatial mean removed and divided by the
luminance std (a global gain and gamma barely change the input), then
encoder  e1 (s1, c0) -> e2 (s2) -> e4 (s4) -> e8 (s8) -> e16 (s16), two 3x3 convs per stage,
decoder  head_16 on e16; 1x1 + up x4 + e4 -> d4 -> head_4; 1x1 + up x4 + e1 -> d1 -> head_1.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class UNetLiteConfig:
    widths: tuple[int, ...] = (16, 24, 48, 64, 96)   # encoder channels at strides 1, 2, 4, 8, 16
    out_channels: tuple[int, ...] = (16, 32, 32)     # feature channels at strides 1, 4, 16
    decoder_width: tuple[int, int] = (16, 48)        # d1, d4 channels
    strides: tuple[int, ...] = (1, 4, 16)
    log_eps: float = 0.03                            # log(rgb + eps) input


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.LeakyReLU(0.1),
        nn.Conv2d(c_out, c_out, 3, padding=1), nn.LeakyReLU(0.1),
    )


class _Head(nn.Module):
    """1x1 conv -> (L2-normalised features (1, C, h, w), sigmoid confidence (1, 1, h, w))."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.proj = nn.Conv2d(c_in, c_out + 1, 1)
        self.c_out = c_out

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = self.proj(x)
        f = F.normalize(y[:, :self.c_out], dim=1, eps=1e-6)
        return f, torch.sigmoid(y[:, self.c_out:])


def _up_to(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


class UNetLite(nn.Module):
    """image (B, 3, H, W) RGB [0, 1] -> [features_0, features_1, features_2, confidence_0..2]."""

    def __init__(self, conf: UNetLiteConfig = UNetLiteConfig()):
        super().__init__()
        if tuple(conf.strides) != (1, 4, 16) or len(conf.widths) != 5 or len(conf.out_channels) != 3:
            raise ValueError("UNetLiteConfig: strides must be (1, 4, 16) with 5 widths and "
                             "3 out_channels")
        self.conf = conf
        w = conf.widths
        self.e1 = _block(3, w[0])
        self.e2 = _block(w[0], w[1], 2)
        self.e4 = _block(w[1], w[2], 2)
        self.e8 = _block(w[2], w[3], 2)
        self.e16 = _block(w[3], w[4], 2)
        d1, d4 = conf.decoder_width
        self.squeeze16 = nn.Conv2d(w[4], w[2], 1)
        self.d4 = nn.Sequential(nn.Conv2d(2 * w[2], d4, 3, padding=1), nn.LeakyReLU(0.1))
        self.squeeze4 = nn.Conv2d(d4, d1, 1)
        self.d1 = nn.Sequential(nn.Conv2d(d1 + w[0], d1, 3, padding=1), nn.LeakyReLU(0.1))
        self.head16 = _Head(w[4], conf.out_channels[2])
        self.head4 = _Head(d4, conf.out_channels[1])
        self.head1 = _Head(d1, conf.out_channels[0])

    def normalised(self, image: torch.Tensor) -> torch.Tensor:
        x = torch.log(image.clamp(0.0, 1.0) + self.conf.log_eps)
        x = x - x.mean(dim=(2, 3), keepdim=True)
        std = torch.sqrt((x.mean(dim=1, keepdim=True) ** 2).mean(dim=(2, 3), keepdim=True) + 1e-4)
        return x / std

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        x1 = self.e1(self.normalised(image))
        x4 = self.e4(self.e2(x1))
        x16 = self.e16(self.e8(x4))
        y4 = self.d4(torch.cat([_up_to(self.squeeze16(x16), x4), x4], dim=1))
        y1 = self.d1(torch.cat([_up_to(self.squeeze4(y4), x1), x1], dim=1))
        (f1, c1), (f4, c4), (f16, c16) = self.head1(y1), self.head4(y4), self.head16(x16)
        h, w = image.shape[-2:]
        f4, c4 = f4[..., :h // 4, :w // 4], c4[..., :h // 4, :w // 4]
        f16, c16 = f16[..., :h // 16, :w // 16], c16[..., :h // 16, :w // 16]
        return [f1, f4, f16, c1, c4, c16]
