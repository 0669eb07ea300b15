"""The ``cloudvision models`` commands through the real entry point."""
from __future__ import annotations

import torch

from cloudvision_vps.cli.main import main
from cloudvision_vps.server.engine.registry import read_model_info


def test_models_list_shows_both_kinds(capsys):
    assert main(["models", "list"]) == 0
    out = capsys.readouterr().out
    assert "dense_features" in out and "global_descriptor" in out and "missing" not in out


def test_models_build_into_folder(tmp_path, capsys):
    assert main(["models", "build", "--out", str(tmp_path), "--seed", "0"]) == 0
    files = sorted(p.name for p in tmp_path.glob("*.onnx"))
    assert files == ["dense_filterbank_v1.onnx", "netvlad_filterbank_v1.onnx"]
    assert "built 2 models" in capsys.readouterr().out


def test_convert_pixloc_command_and_user_error(tmp_path, capsys):
    from test_convert_pixloc import random_pixloc

    state = {f"extractor.{k}": v for k, v in random_pixloc(1).state_dict().items()}
    ckpt = tmp_path / "checkpoint_best.tar"
    torch.save({"conf": {}, "model": state}, str(ckpt))
    out = tmp_path / "pixloc.onnx"
    assert main(["models", "convert-pixloc", str(ckpt), "--out", str(out)]) == 0
    assert read_model_info(out)["name"] == "pixloc"
    assert main(["models", "convert-pixloc", str(tmp_path / "nope.tar"), "--out", str(out)]) == 2
    assert "nope.tar" in capsys.readouterr().err


def test_convert_netvlad_command(tmp_path):
    from test_convert_netvlad import make_struct

    mat = tmp_path / "Pitts30K_struct.mat"
    make_struct(mat)
    out = tmp_path / "netvlad.onnx"
    assert main(["models", "convert-netvlad", str(mat), "--out", str(out)]) == 0
    assert read_model_info(out)["kind"] == "global_descriptor"
