"""Bilinear sampling with gradients: the value is ``sample``'s and the gradient the central
difference of ``sample`` one cell either side (PixLoc's convention), in both memory layouts."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.server.engine.sampling import sample, sample_with_gradient


@pytest.mark.parametrize("cell_major", [False, True])
def test_gradient_is_the_central_difference_of_the_bilinear_value(cell_major):
    rng = np.random.default_rng(0)
    c, h, w = 8, 20, 30
    fmap = rng.normal(size=(c, h, w)).astype(np.float32)
    if cell_major:  # (H, W, C) contiguous seen as (C, H, W), as DenseFeatureNet returns them
        fmap = np.ascontiguousarray(fmap.transpose(1, 2, 0)).transpose(2, 0, 1)
    uv = np.column_stack([rng.uniform(-3, w + 2, 400), rng.uniform(-3, h + 2, 400)])
    value, grad, valid = sample_with_gradient(fmap, uv, margin=2.0)
    ref, ref_valid = sample(fmap, uv, margin=2.0)
    np.testing.assert_array_equal(valid, ref_valid)
    assert 100 < valid.sum() < 400
    np.testing.assert_array_equal(value[valid], ref[valid])
    for k, d in enumerate(([1.0, 0.0], [0.0, 1.0])):
        plus, _ = sample(fmap, uv + d)
        minus, _ = sample(fmap, uv - d)
        np.testing.assert_allclose(grad[valid, :, k], 0.5 * (plus - minus)[valid], atol=2e-6)
    assert grad.shape == (len(uv), c, 2) and grad.dtype == np.float32


def test_margin_below_one_cell_is_refused():
    with pytest.raises(ValueError, match="margin"):
        sample_with_gradient(np.zeros((1, 4, 4), np.float32), np.zeros((1, 2)), margin=0.5)
