"""The trained dense CNN: ONNX contract, recorded provenance, and the training code on a tiny
world (pairs, correspondences, a few deterministic steps, export)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import textured_image
from test_default_models import check_dense_contract

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.server.engine import registry
from cloudvision_vps.models.export import onnx_session, run_onnx
from cloudvision_vps.models.pairs import PairConfig, correspondences, make_pairs
from cloudvision_vps.models.train import TrainConfig


@pytest.fixture(scope="module")
def cnn_path():
    return registry.get_model_path("dense_features", "cnn")


@pytest.mark.parametrize("hw", [(96, 128), (75, 101)])
def test_cnn_meets_the_dense_contract(cnn_path, hw):
    info = registry.read_model_info(cnn_path)
    assert info["kind"] == "dense_features" and info["strides"] == [1, 4, 16]
    out = run_onnx(onnx_session(cnn_path), textured_image(*hw))
    assert set(out) == {f"{p}_{i}" for p in ("features", "confidence") for i in range(3)}
    check_dense_contract(out, info["strides"], info["channels"], hw)
    for level, stride in enumerate(info["strides"]):  # floor(size / stride), like the filter bank
        assert out[f"features_{level}"].shape[2:] == (hw[0] // stride, hw[1] // stride)


def test_cnn_is_small_and_records_its_seed_and_command(cnn_path):
    assert cnn_path.stat().st_size < 2e6
    info = registry.read_model_info(cnn_path)
    assert info["name"] == "cnn" and isinstance(info["seed"], int)
    assert f"cloudvision models build --train --seed {info['seed']}" in info["source"]
    assert "num_pairs" in info["config"] and "widths" in info["model_config"]


def test_cnn_is_the_default_and_the_filter_bank_stays_available():
    assert registry.get_model_path("dense_features") == registry.get_model_path(
        "dense_features", "cnn")
    fb = registry.get_model_path("dense_features", "filterbank")
    assert fb != registry.get_model_path("dense_features") and fb.is_file()


def test_correspondences_of_a_sideways_move_in_front_of_a_wall():
    cam = Camera.pinhole(40, 30, 50.0, 50.0, 19.5, 14.5)
    depth = np.full((30, 40), 2.0, np.float32)
    T_b_a = Pose.from_Rt(np.eye(3), np.array([-0.2, 0.0, 0.0]))   # B is 0.2 m to the right of A
    uv_b, valid = correspondences(cam, depth, cam, depth, T_b_a)
    u = np.arange(40, dtype=np.float32)
    np.testing.assert_allclose(uv_b[..., 0], np.broadcast_to(u - 50.0 * 0.2 / 2.0, (30, 40)),
                               atol=1e-4)
    assert valid[:, 5:].all() and not valid[:, :4].any()      # A's left border leaves B
    occluder = depth.copy()
    occluder[:, :10] = 1.0                                     # something in front in B
    _, valid_occ = correspondences(cam, depth, cam, occluder, T_b_a)
    assert not valid_occ[:, :15].any() and valid_occ[:, 15:].all()


def test_correspondences_check_shapes():
    cam = Camera.pinhole(40, 30, 50.0, 50.0, 19.5, 14.5)
    with pytest.raises(ValueError, match="depth_a"):
        correspondences(cam, np.ones((20, 40), np.float32), cam, np.ones((30, 40), np.float32),
                        Pose.identity())


@pytest.fixture(scope="module")
def tiny_pairs(tmp_path_factory):
    from cloudvision_vps.world import generate_world

    world = generate_world("small", tmp_path_factory.mktemp("w") / "tiny", seed=5,
                           scout_frames=2, robot_frames=2, image_scale=0.25)
    return make_pairs([world], 3, seed=1, conf=PairConfig(crop_hw=(64, 96)))


def test_rendered_pairs_agree_photometrically(tiny_pairs):
    for p in tiny_pairs:
        assert p.rgb_a.shape == (64, 96, 3) and p.valid.mean() >= 0.3
        i, j = np.nonzero(p.valid)
        uv = np.round(p.uv_b[i, j]).astype(int)
        a = p.rgb_a[i, j].astype(float)
        b = p.rgb_b[np.clip(uv[:, 1], 0, 63), np.clip(uv[:, 0], 0, 95)].astype(float)
        shuffled = b[np.random.default_rng(0).permutation(len(b))]
        assert np.abs(a - b).mean() < 0.5 * np.abs(a - shuffled).mean()


def test_training_steps_are_deterministic_and_export(tiny_pairs, tmp_path):
    import torch

    from cloudvision_vps.models.export import dense_output_names, export_onnx
    from cloudvision_vps.models.train import train_unet

    conf = replace(TrainConfig(), steps=2, batch=2, samples=32, log_every=1)
    torch.use_deterministic_algorithms(True)
    try:
        m1, hist = train_unet(tiny_pairs, conf, seed=3)
        m2, _ = train_unet(tiny_pairs, conf, seed=3)
        m3, _ = train_unet(tiny_pairs, conf, seed=4)
    finally:
        torch.use_deterministic_algorithms(False)
    s1, s2, s3 = m1.state_dict(), m2.state_dict(), m3.state_dict()
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    assert not all(torch.equal(s1[k], s3[k]) for k in s1)
    assert len(hist) == 2 and np.isfinite(hist[-1]["loss"]) and len(hist[-1]["acc"]) == 3
    path = export_onnx(m1, tmp_path / "cnn.onnx", dense_output_names(3),
                       {"kind": "dense_features", "strides": [1, 4, 16]})
    out = run_onnx(onnx_session(path), textured_image(64, 80))
    check_dense_contract(out, [1, 4, 16], list(m1.conf.out_channels), (64, 80))


def test_feature_metrics_bilinear_sampling():
    from cloudvision_vps.models.featmetrics import bilinear

    fmap = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)
    out = bilinear(fmap, np.array([[1.0, 2.0], [1.5, 0.0], [10.0, 1.0]]))
    np.testing.assert_allclose(out[0], fmap[:, 2, 1])
    np.testing.assert_allclose(out[1], 0.5 * (fmap[:, 0, 1] + fmap[:, 0, 2]))
    np.testing.assert_allclose(out[2], 0.0)


def test_engine_loads_the_cnn_by_registry_name():
    from cloudvision_vps.server.engine.networks import DenseFeatureNet, resolve_model

    net = DenseFeatureNet(resolve_model("cnn", "dense_features"), num_threads=1)
    assert net.strides == (1, 4, 16)
    image = (textured_image(48, 64)[0].transpose(1, 2, 0) * 255).astype(np.uint8)
    out = net(image, Camera.pinhole(64, 48, 60.0, 60.0, 31.5, 23.5))
    assert [f.shape for f in out.features] == [(16, 48, 64), (32, 12, 16), (32, 3, 4)]
    assert out.cameras[2].width == 4 and out.cameras[2].height == 3


def test_level_metrics_of_identical_maps_are_perfect_and_of_noise_poor():
    import cv2

    from cloudvision_vps.models.featmetrics import MetricsConfig, _level_metrics

    rng = np.random.default_rng(0)
    smooth = np.stack([cv2.GaussianBlur(rng.normal(size=(40, 50)).astype(np.float32), (0, 0), 2.0)
                       for _ in range(8)])
    smooth /= np.linalg.norm(smooth, axis=0, keepdims=True)
    pts = np.round(rng.uniform([6, 6], [43, 33], size=(100, 2)))  # on the pixel grid
    same = _level_metrics(smooth, smooth, pts, pts, MetricsConfig())
    assert same["nn_acc"] == 1.0 and same["basin_level_px"] >= 1.0
    noise = rng.normal(size=smooth.shape).astype(np.float32)
    noise /= np.linalg.norm(noise, axis=0, keepdims=True)
    other = _level_metrics(smooth, noise, pts, pts, MetricsConfig())
    assert other["nn_acc"] < 0.3
