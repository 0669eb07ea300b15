"""Fixtures for the model tests: small deterministic RGB images."""
from __future__ import annotations

import numpy as np
import pytest


def textured_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    """(1, 3, h, w) float32 RGB in [0, 1]: smooth random blobs plus edges, deterministic."""
    import cv2

    rng = np.random.default_rng(seed)
    base = rng.random((h // 4 + 2, w // 4 + 2, 3)).astype(np.float32)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    img[h // 3:h // 2, w // 4:w // 2] *= 0.4
    return np.clip(img, 0, 1).transpose(2, 0, 1)[None].copy()


@pytest.fixture
def image_96x128() -> np.ndarray:
    return textured_image(96, 128)
