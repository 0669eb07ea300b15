"""Explicit registry of the shipped ONNX models and a reader of their metadata.

Light on purpose: numpy-free, torch-free, onnxruntime-free. The metadata reader walks the
top-level fields of the ONNX protobuf (``ModelProto.metadata_props``, field 14) itself, so the
server can inspect a model file without the ``onnx`` package.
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


def read_model_info(path: str | Path) -> dict:
    """The model's metadata_props as a dict; values listed in JSON_KEYS are decoded from JSON.

    Raises ValueError naming the file when it is not a readable ONNX model.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read model file ({exc})") from exc
    try:
        props = _metadata_props(data)
    except (IndexError, ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a valid ONNX model ({exc})") from exc
    info: dict = {}
    for key, value in props:
        if key in JSON_KEYS:
            try:
                info[key] = json.loads(value)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: metadata {key!r} is not JSON: {value!r}") from exc
        else:
            info[key] = value
    return info


# --- minimal protobuf walking (wire format: varint tags, length-delimited fields) -------------

def _varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def _fields(data: bytes):
    """Yield (field_number, wire_type, value) for each top-level field of a message."""
    pos, end = 0, len(data)
    while pos < end:
        tag, pos = _varint(data, pos)
        number, wire = tag >> 3, tag & 7
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 1:
            value, pos = data[pos:pos + 8], pos + 8
        elif wire == 2:
            length, pos = _varint(data, pos)
            if pos + length > end:
                raise ValueError("truncated field")
            value, pos = data[pos:pos + length], pos + length
        elif wire == 5:
            value, pos = data[pos:pos + 4], pos + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        yield number, wire, value


def _metadata_props(data: bytes) -> list[tuple[str, str]]:
    props, saw_graph = [], False
    for number, wire, value in _fields(data):
        if number == 7 and wire == 2:  # ModelProto.graph
            saw_graph = True
        if number == 14 and wire == 2:  # ModelProto.metadata_props (StringStringEntryProto)
            entry = {n: v for n, w, v in _fields(value) if w == 2}
            props.append((entry.get(1, b"").decode("utf-8"), entry.get(2, b"").decode("utf-8")))
    if not saw_graph:
        raise ValueError("no graph in the file")
    return props
