"""VGG feature stacks laid out exactly like ``torchvision.models.vgg*().features`` (no torchvision).

Module indices match torchvision's, so state_dict keys (``features.0.weight`` ...) line up.
"""
from __future__ import annotations

from torch import nn

VGG_CONFIGS: dict[str, list[int | str]] = {
    "vgg11": [64, "M", 128, "M", 256, 256, "M", 512, 512, "M", 512, 512, "M"],
    "vgg13": [64, 64, "M", 128, 128, "M", 256, 256, "M", 512, 512, "M", 512, 512, "M"],
    "vgg16": [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M",
              512, 512, 512, "M"],
    "vgg19": [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M",
              512, 512, 512, 512, "M"],
}


def vgg_layers(name: str, widths: list[int] | None = None) -> list[nn.Module]:
    """Conv3x3(pad 1) + ReLU per width, MaxPool2d(2, 2) per "M", as a flat list of modules.

    ``widths`` overrides the channel counts of the conv layers in order (narrow test nets).
    """
    if name not in VGG_CONFIGS:
        raise ValueError(f"unknown VGG {name!r}; valid: {', '.join(VGG_CONFIGS)}")
    layers: list[nn.Module] = []
    previous, conv_index = 3, 0
    for item in VGG_CONFIGS[name]:
        if item == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            continue
        out = widths[conv_index] if widths is not None else int(item)
        layers += [nn.Conv2d(previous, out, kernel_size=3, padding=1), nn.ReLU(inplace=True)]
        previous, conv_index = out, conv_index + 1
    return layers
