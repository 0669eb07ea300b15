"""NetVLAD converter on a random MATLAB struct laid out like hloc's Pitts30K_struct.mat.

The widths are narrowed (VGG16 / 8, D = 64) so the file stays small; K = 64 as in Pitts30k. The
reference is computed directly from the saved arrays, the way hloc's extractor does.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import textured_image
from scipy.io import savemat
from torch.nn import functional as F

from cloudvision_vps.models.export import onnx_session, run_onnx
from cloudvision_vps.models.netvlad_mat import convert_netvlad, load_netvlad_mat
from cloudvision_vps.server.engine.registry import read_model_info
from cloudvision_vps.models.vgg import VGG_CONFIGS

K, OUT = 64, 128
MEAN_RGB = np.array([122.7, 114.9, 101.4])


def vgg16_layer_types() -> list[str]:
    types = []
    for item in VGG_CONFIGS["vgg16"]:
        types += ["pool"] if item == "M" else ["conv", "relu"]
    return types[:29]  # up to conv5_3


def make_struct(path, seed: int = 0):
    rng = np.random.default_rng(seed)
    widths = [w // 8 for w in VGG_CONFIGS["vgg16"] if w != "M"]
    layers, convs, previous, ci = [], [], 3, 0
    for i, kind in enumerate(vgg16_layer_types()):
        layer = {"name": f"layer{i}", "type": kind, "weights": np.empty((0, 0))}
        if kind == "conv":
            w = rng.normal(0, np.sqrt(2 / (9 * previous)), (3, 3, previous, widths[ci]))
            b = rng.normal(0, 0.05, (widths[ci], 1))
            layer["weights"] = np.array([w.astype(np.float32), b.astype(np.float32)], dtype=object)
            convs.append((w, b))
            previous, ci = widths[ci], ci + 1
        layers.append(layer)
    d = previous
    score = rng.normal(0, 1, (d, K)).astype(np.float32)
    centers = rng.normal(0, 0.2, (d, K)).astype(np.float32)
    wpca = rng.normal(0, 1 / np.sqrt(d * K), (1, 1, d * K, OUT)).astype(np.float32)
    bpca = rng.normal(0, 0.01, (OUT, 1)).astype(np.float32)
    layers.append({"name": "preL2", "type": "normalize", "weights": np.empty((0, 0))})
    layers.append({"name": "vlad", "type": "vlad",
                   "weights": np.array([score, -centers], dtype=object)})  # stored negated
    for name in ("intranorm", "postL2"):
        layers.append({"name": name, "type": "normalize", "weights": np.empty((0, 0))})
    layers.append({"name": "WPCA", "type": "conv", "weights": np.array([wpca, bpca], dtype=object)})
    layers.append({"name": "finalL2", "type": "normalize", "weights": np.empty((0, 0))})
    cell = np.empty(len(layers), dtype=object)
    cell[:] = layers
    net = {"layers": cell, "meta": {"normalization": {"averageImage": MEAN_RGB.reshape(1, 1, 3)}}}
    savemat(str(path), {"net": net})
    return dict(convs=convs, score=score, centers=centers, wpca=wpca[0, 0], bpca=bpca[:, 0])


def reference(arrays, image: np.ndarray) -> np.ndarray:
    """hloc's NetVLAD forward, written directly against the MATLAB arrays."""
    x = torch.clamp(torch.from_numpy(image).double() * 255, 0, 255)
    x = x - torch.tensor(MEAN_RGB).view(1, 3, 1, 1)
    pools_after = {1, 3, 6, 9}  # conv indices followed by a max-pool in VGG16
    for i, (w, b) in enumerate(arrays["convs"]):
        x = F.conv2d(x, torch.from_numpy(w).permute(3, 2, 0, 1), torch.from_numpy(b[:, 0]),
                     padding=1)
        if i < len(arrays["convs"]) - 1:
            x = F.relu(x)
        if i in pools_after:
            x = F.max_pool2d(x, 2, 2)
    x = F.normalize(x.flatten(2), dim=1)                                   # B x D x N
    scores = F.softmax(torch.einsum("dk,bdn->bkn", torch.from_numpy(arrays["score"]).double(),
                                    x), dim=1)
    diff = x.unsqueeze(2) - torch.from_numpy(arrays["centers"]).double()[None, :, :, None]
    desc = F.normalize((scores.unsqueeze(1) * diff).sum(-1), dim=1).reshape(1, -1)
    desc = F.normalize(desc, dim=1)
    desc = desc @ torch.from_numpy(arrays["wpca"]).double() + torch.from_numpy(arrays["bpca"])
    return F.normalize(desc, dim=1).numpy()


@pytest.fixture(scope="module")
def struct(tmp_path_factory):
    path = tmp_path_factory.mktemp("netvlad") / "Pitts30K_struct.mat"
    return path, make_struct(path)


def test_convert_matches_reference_and_meets_contract(struct, tmp_path):
    path, arrays = struct
    out = convert_netvlad(path, tmp_path / "netvlad.onnx")
    info = read_model_info(out)
    assert info["kind"] == "global_descriptor" and info["descriptor_dim"] == OUT
    assert info["num_clusters"] == K
    session = onnx_session(out)
    for hw in [(64, 64), (96, 128)]:
        image = textured_image(*hw, seed=2)
        desc = run_onnx(session, image)["descriptor"]
        assert desc.shape == (1, OUT) and desc.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(desc), 1.0, atol=1e-5)
        err = np.abs(desc - reference(arrays, image)).max()
        assert err < 1e-4, (hw, err)
        with torch.no_grad():
            torch_desc = load_netvlad_mat(path)(torch.from_numpy(image)).numpy()
        assert np.abs(desc - torch_desc).max() < 1e-4


def test_without_whitening_gives_the_raw_vlad(struct, tmp_path):
    path, _ = struct
    model = load_netvlad_mat(path, whiten=False)
    with torch.no_grad():
        desc = model(torch.from_numpy(textured_image(64, 64)))
    assert desc.shape == (1, K * model.head.netvlad.centers.shape[0])


def test_bad_struct_is_rejected_with_the_file_name(tmp_path):
    short = tmp_path / "short.mat"
    savemat(str(short), {"net": {"layers": np.array([{"type": "conv"}], dtype=object)}})
    with pytest.raises(ValueError, match="short.mat.*layers"):
        load_netvlad_mat(short)
    other = tmp_path / "other.mat"
    savemat(str(other), {"something": np.zeros(3)})
    with pytest.raises(ValueError, match="other.mat.*'net'"):
        load_netvlad_mat(other)
