"""ONNX export with the project's contracts: names, dynamic sizes, metadata_props, checks."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)
OPSET = 17


def dense_output_names(num_levels: int) -> list[str]:
    return ([f"features_{i}" for i in range(num_levels)]
            + [f"confidence_{i}" for i in range(num_levels)])


def export_onnx(module, path: str | Path, output_names: list[str], metadata: dict,
                example_hw: tuple[int, int] = (96, 128)) -> Path:
    """Export ``module`` (image (1, 3, H, W) -> outputs) to ``path`` with dynamic H, W.

    ``metadata`` values that are not strings are stored as JSON. Returns the path.
    """
    import onnx
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = module.eval()
    example = torch.rand(1, 3, *example_hw, generator=torch.Generator().manual_seed(0))
    dynamic = {"image": {2: "height", 3: "width"}}
    for name in output_names:
        dynamic[name] = {2: f"{name}_height", 3: f"{name}_width"} if name != "descriptor" else {}
    tmp = path.with_suffix(".tmp.onnx")
    with torch.no_grad():
        torch.onnx.export(module, (example,), str(tmp), input_names=["image"],
                          output_names=output_names, dynamic_axes=dynamic, opset_version=OPSET,
                          do_constant_folding=True, dynamo=False)
    model = onnx.load(str(tmp))
    tmp.unlink()
    del model.metadata_props[:]
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key = key
        entry.value = value if isinstance(value, str) else json.dumps(value)
    model.producer_name = "cloudvision"
    model.producer_version = ""
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    logger.info("wrote %s (%.2f MB)", path, path.stat().st_size / 1e6)
    return path


def onnx_session(path: str | Path, threads: int = 1):
    """An onnxruntime CPU session with ``threads`` intra-op threads."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def run_onnx(session, image: np.ndarray) -> dict[str, np.ndarray]:
    """Run a model on ``image`` (1, 3, H, W) float32; returns outputs by name."""
    names = [o.name for o in session.get_outputs()]
    return dict(zip(names, session.run(names, {"image": np.ascontiguousarray(image, np.float32)})))
