"""The engine runs end to end with models made by the official-weight converters.

Randomly initialised PixLoc (UNet over VGG19) and NetVLAD (VGG16, narrow) checkpoints are
written the way their projects distribute them, converted with ``cloudvision models
convert-pixloc`` / ``convert-netvlad``'s functions, and used by the engine on the synthetic
room. Random weights carry no learned invariance, so the test localizes views of the database
poses (identical content at the true pose must align) and checks the result contract.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cloudvision_vps.geometry import Camera, pose_errors  # noqa: E402
from cloudvision_vps.server.engine import EngineConfig, Localizer  # noqa: E402

from test_convert_netvlad import make_struct  # noqa: E402


def _engine_synthetic():
    """The engine tests' synthetic room (tests/engine/synthetic.py), loaded by path."""
    path = Path(__file__).resolve().parents[1] / "engine" / "synthetic.py"
    spec = importlib.util.spec_from_file_location("_cv_engine_synthetic", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod

CAM = Camera.pinhole(160, 128, 120.0, 120.0, 79.5, 63.5)


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    from cloudvision_vps.models.netvlad_mat import convert_netvlad
    from cloudvision_vps.models.pixloc import DEFAULT_CONF, PixLocUNet, convert_pixloc

    tmp = tmp_path_factory.mktemp("converted")
    torch.manual_seed(0)
    model = PixLocUNet(DEFAULT_CONF).eval()
    state = {f"extractor.{k}": v for k, v in model.state_dict().items()}
    conf = {"model": {"name": "two_view_refiner", "extractor": {"name": "unet", **DEFAULT_CONF}}}
    torch.save({"conf": conf, "model": state}, str(tmp / "checkpoint_best.tar"))
    dense = convert_pixloc(tmp / "checkpoint_best.tar", tmp / "pixloc.onnx")
    make_struct(tmp / "Pitts30K_struct.mat")
    glob = convert_netvlad(tmp / "Pitts30K_struct.mat", tmp / "netvlad.onnx")
    return dense, glob


def test_engine_runs_with_converted_pixloc_and_netvlad(converted):
    dense, glob = converted
    syn = _engine_synthetic()
    scene = syn.RoomScene(3)
    db = syn.orbit_poses(6)
    m = syn.make_map(scene, CAM, db, spacing=0.05)
    # min_confidence 0: the confidence is fitted for the shipped model on full-size images
    # (calibration.py); a random-weight network on 160 x 128 views is outside that fit (its
    # right poses score ~0.77 against the 0.90 default), and the contract is what is tested
    loc = Localizer.from_config(EngineConfig(
        dense_features=str(dense), global_descriptor=str(glob), num_threads=1,
        num_references=2, dense_max_side=None, retrieval_max_side=None, min_confidence=0.0))
    pm = loc.prepare_map(m)
    for i in (0, 3):
        image = scene.render(CAM, db[i])[0]
        res = loc.localize(pm, image, CAM)
        assert res.status == "localized", res.message
        dt, dr = pose_errors(res.T_map_cam, db[i])
        assert dt < 0.01 and dr < 0.2, (dt, dr)
        assert {"retrieve", "extract", "align", "verify", "total"} <= set(res.timings_ms)
        assert res.covariance.shape == (6, 6) and 0.0 <= res.confidence <= 1.0
