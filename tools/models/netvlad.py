"""NetVLAD pooling (Arandjelovic et al., CVPR 2016) and the default global descriptor model.

The layer mirrors hloc's ``NetVLADLayer`` (parameter names, layouts and the D-major flattening of
the (D, K) residual matrix) so that the official Pitts30k weights load into it unchanged.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .filterbank import DenseFilterBank, FilterBankConfig, FilterBankLevel


class NetVLADLayer(nn.Module):
    """x (B, D, N) L2-normalised local features -> (B, D * K) intra-normalised, L2-normalised VLAD.

    score_proj: 1x1 Conv1d D -> K (soft assignment, softmax over K); centers: (D, K).
    """

    def __init__(self, input_dim: int, num_clusters: int, score_bias: bool = False):
        super().__init__()
        self.score_proj = nn.Conv1d(input_dim, num_clusters, kernel_size=1, bias=score_bias)
        self.centers = nn.Parameter(torch.empty(input_dim, num_clusters))
        nn.init.xavier_uniform_(self.centers)
        self.output_dim = input_dim * num_clusters

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        scores = F.softmax(self.score_proj(x), dim=1)                    # (B, K, N)
        # sum_n a_kn (x_n - c_k) = x a^T - c * sum_n a_kn, without the (B, D, K, N) tensor
        desc = torch.bmm(x, scores.transpose(1, 2)) - self.centers.unsqueeze(0) * scores.sum(-1).unsqueeze(1)
        desc = F.normalize(desc, dim=1)                                  # intra-normalisation
        return F.normalize(desc.reshape(b, -1), dim=1)


class GlobalHead(nn.Module):
    """Local feature map (B, D, h, w) -> descriptor (B, out): NetVLAD, optional whitening, L2."""

    def __init__(self, input_dim: int, num_clusters: int, whiten_dim: int | None,
                 score_bias: bool = False, prenormalise: bool = True):
        super().__init__()
        self.netvlad = NetVLADLayer(input_dim, num_clusters, score_bias=score_bias)
        self.prenormalise = prenormalise
        self.whiten = nn.Linear(self.netvlad.output_dim, whiten_dim) if whiten_dim else None

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = features.flatten(2)
        if self.prenormalise:
            x = F.normalize(x, dim=1)
        desc = self.netvlad(x)
        if self.whiten is not None:
            desc = F.normalize(self.whiten(desc), dim=1)
        return desc


class FilterBankLocal(nn.Module):
    """image (1, 3, H, W) -> local features (1, 11 * len(sigmas) + 1, H / s, W / s) for NetVLAD."""

    def __init__(self, stride: int = 8, sigmas: tuple[float, ...] = (1.0, 2.0)):
        super().__init__()
        conf = FilterBankConfig(strides=(stride, stride), sigmas=(sigmas, sigmas))
        self.stride = stride
        self.normalise = DenseFilterBank(conf)  # only its colour normalisation is used
        self.level = FilterBankLevel(sigmas, conf)
        self.channels = 11 * len(sigmas) + 1

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = F.avg_pool2d(self.normalise.normalised(image), self.stride)
        return self.level(x)[0]


class GlobalDescriptorModel(nn.Module):
    """image (1, 3, H, W) RGB [0, 1] -> descriptor (1, D): backbone, then GlobalHead."""

    def __init__(self, backbone: nn.Module, head: GlobalHead):
        super().__init__()
        self.backbone = backbone
        self.head = head

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(image))
