"""Reproducible offline training images: augmented crops of scikit-image's bundled pictures."""
from __future__ import annotations

import numpy as np

# Pictures bundled with scikit-image (no download); grey ones are tinted at random.
SKIMAGE_IMAGES = ("astronaut", "brick", "camera", "cat", "coffee", "coins", "grass", "gravel",
                  "hubble_deep_field", "immunohistochemistry", "moon", "rocket", "retina",
                  "text", "clock", "page", "chelsea", "colorwheel")


def _load(name: str) -> np.ndarray:
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.dtype != np.uint8:
        raise ValueError(f"skimage.data.{name}: expected an 8-bit picture, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[..., :3])


def augmented_crops(count: int, size_hw: tuple[int, int], seed: int) -> np.ndarray:
    """(count, 3, H, W) float32 RGB in [0, 1] on 1/255 steps: random crops, rescaling, flips,
    exposure, tint.

    Bit-identical on every CPU, so that a rebuild of the models fitted on them gives the same
    file (docs/MODELS.md, "Reproducible builds"): the pictures stay 8-bit, are resized with
    OpenCV's bit-exact fixed-point bilinear filter (``INTER_LINEAR_EXACT``), and the exposure
    and gamma go through a 256-entry table per channel, rounded to 8 bits (float32 resizing
    and ``**`` differ in their last bits between SIMD builds, and the fits amplify that).
    """
    import cv2

    rng = np.random.default_rng(seed)
    sources = [_load(n) for n in SKIMAGE_IMAGES]
    levels = np.arange(256, dtype=np.float64) / 255.0
    h, w = size_hw
    out = np.empty((count, 3, h, w), np.float32)
    for i in range(count):
        img = sources[i % len(sources)]
        scale = rng.uniform(0.35, 1.2) * max(h / img.shape[0], w / img.shape[1], 0.3)
        scale = max(scale, h / img.shape[0], w / img.shape[1])
        resized = cv2.resize(img, (int(np.ceil(img.shape[1] * scale)),
                                   int(np.ceil(img.shape[0] * scale))),
                             interpolation=cv2.INTER_LINEAR_EXACT)
        y = rng.integers(0, resized.shape[0] - h + 1)
        x = rng.integers(0, resized.shape[1] - w + 1)
        crop = resized[y:y + h, x:x + w]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        gain = rng.uniform(0.5, 1.4) * rng.uniform(0.85, 1.15, size=3)
        gamma = rng.uniform(0.7, 1.4)
        for ch in range(3):
            table = np.round(255.0 * np.clip(levels * gain[ch], 0, 1) ** gamma).astype(np.uint8)
            out[i, ch] = table[crop[..., ch]]
    return out / np.float32(255.0)
