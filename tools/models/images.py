"""Reproducible offline training images: augmented crops of scikit-image's bundled pictures."""
from __future__ import annotations

import numpy as np

# Pictures bundled with scikit-image (no download); grey ones are tinted at random.
SKIMAGE_IMAGES = ("astronaut", "brick", "camera", "cat", "coffee", "coins", "grass", "gravel",
                  "hubble_deep_field", "immunohistochemistry", "moon", "rocket", "retina",
                  "text", "clock", "page", "chelsea", "colorwheel")


def _load(name: str) -> np.ndarray:
    import skimage.data

    img = getattr(skimage.data, name)()
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3].astype(np.float32) / 255.0


def augmented_crops(count: int, size_hw: tuple[int, int], seed: int) -> np.ndarray:
    """(count, 3, H, W) float32 RGB in [0, 1]: random crops, rescaling, flips, exposure, tint."""
    import cv2

    rng = np.random.default_rng(seed)
    sources = [_load(n) for n in SKIMAGE_IMAGES]
    h, w = size_hw
    out = np.empty((count, 3, h, w), np.float32)
    for i in range(count):
        img = sources[i % len(sources)]
        scale = rng.uniform(0.35, 1.2) * max(h / img.shape[0], w / img.shape[1], 0.3)
        scale = max(scale, h / img.shape[0], w / img.shape[1])
        resized = cv2.resize(img, (int(np.ceil(img.shape[1] * scale)),
                                   int(np.ceil(img.shape[0] * scale))),
                             interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
        y = rng.integers(0, resized.shape[0] - h + 1)
        x = rng.integers(0, resized.shape[1] - w + 1)
        crop = resized[y:y + h, x:x + w]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        gain = rng.uniform(0.5, 1.4) * rng.uniform(0.85, 1.15, size=3)
        crop = np.clip(crop * gain, 0, 1) ** rng.uniform(0.7, 1.4)
        out[i] = np.transpose(crop, (2, 0, 1))
    return out
