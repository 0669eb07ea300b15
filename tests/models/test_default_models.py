"""The shipped defaults meet the ONNX contracts, behave as designed, and rebuild reproducibly."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import textured_image

from cloudvision_vps.server.engine import registry
from cloudvision_vps.models.export import onnx_session, run_onnx


@pytest.fixture(scope="module")
def dense():
    return onnx_session(registry.get_model_path("dense_features", "filterbank"))


@pytest.fixture(scope="module")
def glob():
    return onnx_session(registry.get_model_path("global_descriptor"))


def check_dense_contract(outputs: dict, strides: list[int], channels: list[int], hw):
    for level, (stride, c) in enumerate(zip(strides, channels)):
        f, conf = outputs[f"features_{level}"], outputs[f"confidence_{level}"]
        assert f.dtype == np.float32 and conf.dtype == np.float32
        assert f.shape[:2] == (1, c) and conf.shape[:2] == (1, 1)
        assert f.shape[2:] == conf.shape[2:]
        assert abs(f.shape[2] - hw[0] / stride) <= 16 / stride + 1
        assert abs(f.shape[3] - hw[1] / stride) <= 16 / stride + 1
        np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-4)
        assert conf.min() >= 0.0 and conf.max() <= 1.0 and np.isfinite(conf).all()


@pytest.mark.parametrize("hw", [(96, 128), (75, 101)])
def test_dense_contract(dense, hw):
    info = registry.read_model_info(registry.get_model_path("dense_features", "filterbank"))
    out = run_onnx(dense, textured_image(*hw))
    assert set(out) == {f"{p}_{i}" for p in ("features", "confidence") for i in range(3)}
    check_dense_contract(out, info["strides"], info["channels"], hw)
    for level, stride in enumerate(info["strides"]):  # area convention: floor(size / stride)
        assert out[f"features_{level}"].shape[2:] == (hw[0] // stride, hw[1] // stride)


def test_dense_is_invariant_to_exposure_and_gamma(dense, image_96x128):
    a = run_onnx(dense, image_96x128)
    b = run_onnx(dense, (0.6 * image_96x128) ** 1.25)
    for level in range(3):
        cos = np.sum(a[f"features_{level}"] * b[f"features_{level}"], axis=1)
        assert np.median(cos) > 0.97, level
        diff = np.abs(a[f"confidence_{level}"] - b[f"confidence_{level}"])
        assert np.median(diff) < 0.05 and np.quantile(diff, 0.99) < 0.15, level


def test_dense_flat_image_has_low_confidence(dense):
    out = run_onnx(dense, np.full((1, 3, 64, 64), 0.5, np.float32))
    for level in range(3):
        assert out[f"confidence_{level}"].max() < 0.05


def test_dense_fine_level_cost_has_a_sharp_minimum_at_the_true_shift(dense):
    """Shift the image by d pixels: matching cost vs. hypothesised shift is minimal at d."""
    img = textured_image(96, 128, seed=3)
    shift = 3
    moved = np.roll(img, shift, axis=3)
    f0 = run_onnx(dense, img)["features_0"][0]
    f1 = run_onnx(dense, moved)["features_0"][0]
    inner = (slice(None), slice(10, -10), slice(10, -10))
    costs = [np.mean(np.sum((np.roll(f0, s, axis=2)[inner] - f1[inner]) ** 2, axis=0))
             for s in range(-1, 8)]
    assert int(np.argmin(costs)) - 1 == shift
    assert costs[shift + 1] < 0.05 * np.median(costs)
    # basin: the cost rises monotonically up to 3 px away from the optimum on both sides
    assert all(np.diff(costs[shift + 1:]) [:3] > 0) and all(np.diff(costs[:shift + 2])[-3:] < 0)


def test_global_contract_and_discrimination(glob):
    info = registry.read_model_info(registry.get_model_path("global_descriptor"))
    d = {}
    for seed, hw in [(0, (96, 128)), (1, (75, 101)), (2, (96, 128))]:
        out = run_onnx(glob, textured_image(*hw, seed=seed))
        desc = out["descriptor"]
        assert desc.dtype == np.float32 and desc.shape == (1, info["descriptor_dim"])
        np.testing.assert_allclose(np.linalg.norm(desc), 1.0, atol=1e-4)
        d[seed] = desc[0]
    same = run_onnx(glob, np.clip(textured_image(96, 128, seed=0) * 0.7, 0, 1))["descriptor"][0]
    assert same @ d[0] > 0.9
    assert same @ d[0] > max(same @ d[1], same @ d[2]) + 0.2


def _initializers(path) -> dict[str, np.ndarray]:
    import onnx
    from onnx import numpy_helper

    return {t.name: numpy_helper.to_array(t) for t in onnx.load(str(path)).graph.initializer}


def test_fresh_build_matches_shipped(tmp_path, image_96x128):
    """A rebuild on this machine gives the shipped weights, whichever CPU built them.

    Tolerance, and why it holds across CPUs and BLAS builds: the build is bit-stable by
    construction (tools/models/images.py, build.py): 8-bit training crops made with integer
    arithmetic only, the fit in float64, the weights rounded to float32 at export. The only
    remaining differences are float64 summation orders (~1e-16 relative), which change a
    float32 weight only where it sits on a rounding boundary: at most a few ulps, measured
    as 12 of 13 tensors bit-identical and the 13th within 1 ulp after 1-ulp noise on every
    float64 feature. The outputs of both files then run through the same onnxruntime here.
    """
    from cloudvision_vps.models.build import build_all

    paths = build_all(tmp_path, seed=0)
    for path in paths:
        shipped = registry.WEIGHTS_DIR / path.name
        assert registry.read_model_info(path) == registry.read_model_info(shipped)
        fresh, ref = _initializers(path), _initializers(shipped)
        assert fresh.keys() == ref.keys()
        for name in fresh:
            np.testing.assert_array_max_ulp(fresh[name], ref[name], maxulp=4)
        a = run_onnx(onnx_session(path), image_96x128)
        b = run_onnx(onnx_session(shipped), image_96x128)
        for name in a:
            np.testing.assert_allclose(a[name], b[name], atol=1e-6, err_msg=name)


def test_build_depends_on_seed(tmp_path, image_96x128):
    from cloudvision_vps.models.build import build_global

    path = build_global(tmp_path, seed=1)
    shipped = registry.get_model_path("global_descriptor")
    a = run_onnx(onnx_session(path), image_96x128)["descriptor"]
    b = run_onnx(onnx_session(shipped), image_96x128)["descriptor"]
    assert registry.read_model_info(path)["seed"] == 1
    assert not np.allclose(a, b, atol=1e-3)
