"""Explicit registry of the shipped ONNX models and the one reader of their metadata.

Importing it, ``get_model_path`` and ``list_models`` load nothing heavy (the ``cloudvision``
CLI lists models with them). The metadata (``metadata_props``) is read by onnxruntime, the
server layer's runtime, imported on first use: ``model_metadata(session)`` for a session the
engine already holds, ``read_model_info(path)`` for a file.
"""
from __future__ import annotations

import json
from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

# kind -> name -> file name inside WEIGHTS_DIR. Add a model here and in build.py.
MODELS: dict[str, dict[str, str]] = {
    "dense_features": {
        # the CNN: measured more accurate than the filter bank on wide baselines and on
        # 7-Scenes (docs/MODELS.md, "Engine accuracy, second round")
        "default": "dense_unet_lite_v1.onnx",
        "cnn": "dense_unet_lite_v1.onnx",
        # the CNN fine-tuned on real posed RGB-D pairs (tum-fr1-rpy map frames) + synthetic
        # ones (`cloudvision models build --only-real --real-tum DIR`); not the default: on
        # tum-fr1-rpy it localizes fewer queries than cnn (tools/models/README.md)
        "cnn_real": "dense_unet_lite_real_v1.onnx",
        "filterbank": "dense_filterbank_v1.onnx",
    },
    "global_descriptor": {
        "default": "netvlad_filterbank_v1.onnx",
    },
}
KINDS = tuple(MODELS)
# metadata_props whose values are JSON (lists, numbers); the others are plain strings.
JSON_KEYS = ("strides", "channels", "descriptor_dim", "num_clusters", "seed", "feature_stride")


class ModelNotFoundError(LookupError):
    """An unknown model kind/name, or a registered model whose file is missing."""


def get_model_path(kind: str, name: str = "default") -> Path:
    """Path of the shipped model ``name`` of ``kind`` (``dense_features`` | ``global_descriptor``).

    Raises ModelNotFoundError listing the valid kinds/names, or telling how to build a missing file.
    """
    if kind not in MODELS:
        raise ModelNotFoundError(f"unknown model kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    names = MODELS[kind]
    if name not in names:
        raise ModelNotFoundError(
            f"unknown {kind} model {name!r}; valid names: {', '.join(names)}")  # default first
    path = WEIGHTS_DIR / names[name]
    if not path.is_file():
        raise ModelNotFoundError(
            f"model file {path} is missing; run `cloudvision models build` to regenerate it")
    return path


def list_models() -> list[dict]:
    """One dict per registered model: ``kind``, ``name``, ``path`` (str), ``exists`` (bool)."""
    rows = []
    for kind, names in MODELS.items():
        for name, file_name in names.items():
            path = WEIGHTS_DIR / file_name
            rows.append({"kind": kind, "name": name, "path": str(path), "exists": path.is_file()})
    return rows


def model_metadata(session, where: str | Path = "model") -> dict:
    """An onnxruntime session's metadata_props as a dict; values of the keys in JSON_KEYS are
    decoded from JSON (ValueError naming ``where`` when one is not JSON)."""
    info: dict = {}
    for key, value in session.get_modelmeta().custom_metadata_map.items():
        if key in JSON_KEYS:
            try:
                info[key] = json.loads(value)
            except json.JSONDecodeError:
                raise ValueError(f"{where}: metadata {key!r} is not JSON: {value!r}") from None
        else:
            info[key] = value
    return info


def read_model_info(path: str | Path) -> dict:
    """The model file's metadata_props as a dict (``model_metadata``).

    Raises ValueError naming the file when it is not a readable ONNX model.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: cannot read model file (no such file)")
    try:
        import onnxruntime as ort
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("reading model metadata needs onnxruntime: "
                          "pip install 'cloudvision-vps[server]'") from exc
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL  # load only
    try:
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime's errors are pybind11 types
        raise ValueError(f"{path}: not a valid ONNX model ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
    return model_metadata(session, path)
