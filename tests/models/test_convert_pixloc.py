"""PixLoc converter on a randomly initialised checkpoint of the official architecture."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import textured_image
from test_default_models import check_dense_contract

from cloudvision_vps.models.export import onnx_session, run_onnx
from cloudvision_vps.models.pixloc import (
    DEFAULT_CONF,
    PaddedPixLoc,
    PixLocUNet,
    convert_pixloc,
    load_pixloc,
)
from cloudvision_vps.server.engine.registry import read_model_info

# Keys of the released PixLoc checkpoints' extractor (UNet over torchvision's vgg19.features).
OFFICIAL_KEYS = [
    "encoder.0.0.weight", "encoder.0.2.bias", "encoder.1.1.weight", "encoder.1.3.weight",
    "encoder.2.1.weight", "encoder.2.7.bias", "encoder.3.7.weight", "encoder.4.1.weight",
    "encoder.4.7.bias", "decoder.0.layers.0.weight", "decoder.0.layers.1.running_var",
    "decoder.3.layers.1.num_batches_tracked", "adaptation.0.0.weight", "adaptation.2.0.bias",
    "uncertainty.0.0.weight", "uncertainty.2.0.bias",
]


def random_pixloc(seed: int = 0) -> PixLocUNet:
    torch.manual_seed(seed)
    model = PixLocUNet(DEFAULT_CONF)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.2, 0.2)
    return model.eval()


@pytest.fixture(scope="module")
def fake_checkpoint(tmp_path_factory):
    """A checkpoint_best.tar saved the way PixLoc's trainer saves it."""
    model = random_pixloc()
    state = {f"extractor.{k}": v for k, v in model.state_dict().items()}
    for i in range(3):  # duplicate_optimizer_per_scale: one damping per level
        state[f"optimizer.{i}.dampingnet.const"] = torch.zeros(6)
    conf = {"model": {"name": "two_view_refiner", "extractor": {"name": "unet", **DEFAULT_CONF,
                                                               "checkpointed": True}}}
    path = tmp_path_factory.mktemp("pixloc") / "checkpoint_best.tar"
    torch.save({"conf": conf, "model": state}, str(path))
    return path, model


def test_architecture_has_the_official_parameter_names():
    keys = set(random_pixloc().state_dict())
    missing = [k for k in OFFICIAL_KEYS if k not in keys]
    assert not missing
    assert not any(k.startswith("encoder.5") for k in keys)  # vgg19 cut after its 4th pool


def test_convert_matches_torch_and_meets_contract(fake_checkpoint, tmp_path):
    ckpt, model = fake_checkpoint
    out = convert_pixloc(ckpt, tmp_path / "pixloc.onnx")
    info = read_model_info(out)
    assert info["kind"] == "dense_features" and info["strides"] == [1, 4, 16]
    assert info["channels"] == [32, 128, 128]
    session = onnx_session(out)
    for hw in [(64, 96), (72, 100)]:  # the second is not a multiple of 16 (padding path)
        image = textured_image(*hw, seed=1)
        got = run_onnx(session, image)
        with torch.no_grad():  # the unpadded official network where sizes allow, else padded
            net = model if hw[0] % 16 == 0 and hw[1] % 16 == 0 else PaddedPixLoc(model)
            ref = net(torch.from_numpy(image))
        names = [f"features_{i}" for i in range(3)] + [f"confidence_{i}" for i in range(3)]
        for name, r in zip(names, ref):
            err = np.abs(got[name] - r.numpy()).max()
            assert err < 1e-4, (hw, name, err)
        check_dense_contract(got, info["strides"], info["channels"], hw)
        for level, s in enumerate(info["strides"]):
            assert got[f"features_{level}"].shape[2:] == (-(-hw[0] // s), -(-hw[1] // s))


def test_loaded_checkpoint_equals_saved_model(fake_checkpoint):
    ckpt, model = fake_checkpoint
    loaded = load_pixloc(ckpt)
    for (k, a), (k2, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and torch.equal(a, b)


def test_mismatched_checkpoint_is_rejected_with_the_file_name(fake_checkpoint, tmp_path):
    ckpt, _ = fake_checkpoint
    data = torch.load(str(ckpt), weights_only=True)
    del data["model"]["extractor.adaptation.0.0.weight"]
    bad = tmp_path / "bad.tar"
    torch.save(data, str(bad))
    with pytest.raises(ValueError, match=r"(?s)bad\.tar.*adaptation\.0\.0\.weight"):
        load_pixloc(bad)
    junk = tmp_path / "junk.tar"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.tar"):
        load_pixloc(junk)
