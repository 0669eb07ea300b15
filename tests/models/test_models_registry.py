"""Registry: explicit names, helpful errors, metadata read without onnx/onnxruntime."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cloudvision_vps.server.engine import registry


def test_default_paths_exist_and_kinds_match():
    for kind in registry.KINDS:
        path = registry.get_model_path(kind)
        assert path.is_file() and path.suffix == ".onnx"
        assert registry.read_model_info(path)["kind"] == kind


def test_unknown_kind_and_name_list_valid_ones():
    with pytest.raises(registry.ModelNotFoundError, match="dense_features"):
        registry.get_model_path("nope")
    with pytest.raises(registry.ModelNotFoundError, match="valid names: default"):
        registry.get_model_path("dense_features", "nope")


def test_missing_file_tells_to_build(monkeypatch, tmp_path):
    monkeypatch.setattr(registry, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(registry.ModelNotFoundError, match="cloudvision models build"):
        registry.get_model_path("global_descriptor")
    assert not any(row["exists"] for row in registry.list_models())


def test_metadata_matches_onnx_package():
    import onnx

    for kind in registry.KINDS:
        path = registry.get_model_path(kind)
        expected = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
        info = registry.read_model_info(path)
        assert set(info) == set(expected)
        for key, value in info.items():
            if key in registry.JSON_KEYS:
                assert json.loads(expected[key]) == value, key
            else:
                assert expected[key] == value, key


def test_dense_metadata_is_decoded():
    info = registry.read_model_info(registry.get_model_path("dense_features"))
    assert info["strides"] == [1, 4, 16]
    assert len(info["channels"]) == 3


def test_bad_file_raises_value_error_naming_it(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\xff\xff\xff\xff not a model")
    with pytest.raises(ValueError, match="bad.onnx"):
        registry.read_model_info(bad)
    with pytest.raises(ValueError, match="missing.onnx"):
        registry.read_model_info(tmp_path / "missing.onnx")


def test_registry_import_is_light():
    """Finding and listing models loads nothing heavy; reading metadata loads onnxruntime
    (the one metadata reader, the engine's runtime) and nothing else of the heavy set."""
    code = ("import sys, cloudvision_vps.server.engine.registry as r; r.list_models(); "
            "p = r.get_model_path('dense_features'); heavy = {'torch', 'onnxruntime', 'onnx', "
            "'numpy'} & set(sys.modules); assert not heavy, heavy; r.read_model_info(p); "
            "heavy = {'torch', 'onnx', 'cv2', 'faiss'} & set(sys.modules); assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_session_and_file_metadata_agree():
    import onnxruntime as ort

    path = registry.get_model_path("dense_features")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    info = registry.model_metadata(session, path)
    assert info == registry.read_model_info(path)
    assert isinstance(info["strides"], list) and info["kind"] == "dense_features"
