"""ONNX runtime wrappers: contracts, resizing, errors."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera
from cloudvision_vps.server.engine.networks import (
    DenseFeatureNet, GlobalDescriptorNet, check_image, resize_for, resolve_model,
)


def test_dense_outputs_and_cameras(tiny_models):
    net = DenseFeatureNet(tiny_models[0], num_threads=1)
    assert net.strides == (1, 2, 4)
    img = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    cam = Camera.pinhole(64, 48, 50, 50, 31.5, 23.5)
    out = net(img, cam)
    assert [f.shape for f in out.features] == [(9, 48, 64), (9, 24, 32), (9, 12, 16)]
    assert all(c.shape == f.shape[1:] for c, f in zip(out.confidences, out.features))
    np.testing.assert_allclose(np.linalg.norm(out.features[1], axis=0), 1.0, atol=1e-4)
    assert out.cameras[2].width == 16 and out.cameras[2].fx == pytest.approx(12.5)
    # resized input: same level cameras relative to the original camera
    small = DenseFeatureNet(tiny_models[0], num_threads=1, max_side=32)(img, cam)
    assert small.features[0].shape == (9, 24, 32)
    assert small.cameras[0].fx == pytest.approx(25.0)
    with pytest.raises(ValueError, match="camera"):
        net(img, Camera.pinhole(10, 10, 5, 5, 5, 5))


def test_global_descriptor_unit_norm(tiny_models):
    net = GlobalDescriptorNet(tiny_models[1], num_threads=1, max_side=64)
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    d = net(img)
    assert d.shape == (144,) and d.dtype == np.float32
    assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-5)


def test_bad_models_and_inputs(tmp_path, tiny_models):
    from tiny_models import export_dense

    bad = export_dense(tmp_path / "bad.onnx", outputs_ok=False)
    with pytest.raises(ValueError, match="outputs"):
        DenseFeatureNet(bad)
    with pytest.raises(ValueError, match="descriptor"):
        GlobalDescriptorNet(tiny_models[0])
    with pytest.raises(FileNotFoundError):
        DenseFeatureNet(tmp_path / "missing.onnx")
    with pytest.raises(FileNotFoundError):
        resolve_model(str(tmp_path / "missing.onnx"), "dense_features")
    assert resolve_model(str(tiny_models[0]), "dense_features") == tiny_models[0]
    with pytest.raises(ValueError, match="uint8"):
        check_image(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        check_image(np.zeros((4, 4), np.uint8))
    img, s = resize_for(np.zeros((100, 200, 3), np.uint8), 50)
    assert img.shape == (25, 50, 3) and s == pytest.approx(0.25)


def test_engine_puts_numpy_blas_on_one_thread(tiny_models):
    """Localizer.from_config limits every loaded BLAS to one thread (its products are small:
    a second thread only spins, docs/PERFORMANCE.md "BLAS"); undone here for the other tests."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from cloudvision_vps.server.engine import Localizer

    with threadpool_limits(limits=2, user_api="blas"):  # restored on exit
        Localizer.from_config({"dense_features": str(tiny_models[0]),
                               "global_descriptor": str(tiny_models[1]), "num_threads": 1})
        blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
        assert blas and all(i["num_threads"] == 1 for i in blas), blas
