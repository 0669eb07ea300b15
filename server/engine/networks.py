"""ONNX runtime wrappers of the two networks; both take a model PATH (tests pass any file).

Contracts (docs/ARCHITECTURE.md "Models"): input ``image`` float32 (1, 3, H, W) RGB in [0, 1];
dense features give ``features_l`` (1, C_l, H_l, W_l) and ``confidence_l`` (1, 1, H_l, W_l)
with level strides in the metadata (``strides``); the global descriptor gives ``descriptor``
(1, D), L2-normalised. Images are resized (area) so that max(W, H) <= ``max_side``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera

from .registry import model_metadata

log = logging.getLogger(__name__)


def _session(path: Path, num_threads: int):
    try:
        import onnxruntime as ort
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("onnxruntime is needed: pip install 'cloudvision-vps[server]'") from exc
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file not found: {path}")
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(num_threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # idle threads sleep instead of spinning: with 2 threads on 2 cores, spinning measured
    # no faster and takes the other request's core
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise ValueError(f"{path}: cannot load ONNX model ({exc})") from exc
    inputs = [i.name for i in sess.get_inputs()]
    if inputs != ["image"]:
        raise ValueError(f"{path}: model must take one input named 'image', has {inputs}")
    return sess


def limit_blas_threads() -> None:
    """Every BLAS of the engine's libraries on one thread, for the whole process
    (threadpoolctl): numpy's, OpenCV's (its matrix product matches the keypoints) and FAISS's
    each bring an OpenBLAS, loaded here first so that the limit reaches them. The engine's
    products are small (6 x 6 normal equations, (N, 6) Jacobians, 1000 x 15,000 descriptor
    distances): the extra threads mostly spin. Measured on 2 cores, the same poses query for
    query: CPU per query p50 360 -> 251 ms on tum-fr1-rpy and 263 -> 206 ms on world-small at
    the same wall time (docs/PERFORMANCE.md, 2026-12-17, "BLAS"). FAISS's OpenBLAS is built on
    OpenMP, so the calling thread's OpenMP goes to one thread too; onnxruntime keeps
    ``num_threads``."""
    import cv2  # noqa: F401 - loads OpenCV's OpenBLAS
    import faiss  # noqa: F401 - loads FAISS's
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """(H, W, 3) uint8 RGB, checked."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name} must be an (H, W, 3) array, got {getattr(image, 'shape', None)}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 RGB, got {image.dtype}")
    return image


def resize_for(image: np.ndarray, max_side: int | None) -> tuple[np.ndarray, float]:
    """Area-resize so max(W, H) <= max_side -> (image, scale) (scale 1 when no resize)."""
    h, w = image.shape[:2]
    if not max_side or max(h, w) <= max_side:
        return image, 1.0
    import cv2

    s = max_side / max(h, w)
    out = cv2.resize(image, (max(round(w * s), 1), max(round(h * s), 1)),
                     interpolation=cv2.INTER_AREA)
    return out, s


def _to_input(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0


@dataclass(frozen=True)
class DenseFeatures:
    """Per level l (finest first): features (C_l, H_l, W_l) float32 (views of cell-major
    (H_l, W_l, C_l) arrays), confidence (H_l, W_l) float32 and the camera of that level
    (``camera.scaled`` convention)."""

    features: list
    confidences: list
    cameras: list
    strides: tuple[int, ...]


class DenseFeatureNet:
    """The dense feature extractor. ``__call__(image (H, W, 3) uint8, camera) -> DenseFeatures``."""

    def __init__(self, path: str | Path, num_threads: int = 2, max_side: int | None = None):
        self.path = Path(path)
        self.session = _session(self.path, num_threads)
        self.max_side = max_side
        outs = [o.name for o in self.session.get_outputs()]
        n = sum(1 for o in outs if o.startswith("features_"))
        expected = [f"features_{i}" for i in range(n)] + [f"confidence_{i}" for i in range(n)]
        if n == 0 or sorted(outs) != sorted(expected):
            raise ValueError(f"{self.path}: dense model outputs must be {expected}, got {outs}")
        self.output_names = expected
        self.num_levels = n
        meta = model_metadata(self.session, self.path)
        try:
            self.strides = tuple(int(s) for s in meta["strides"])
        except (KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{self.path}: metadata 'strides' missing or invalid ({exc})") from None
        if len(self.strides) != n:
            raise ValueError(f"{self.path}: {n} levels but strides {list(self.strides)}")

    def __call__(self, image: np.ndarray, camera: Camera) -> DenseFeatures:
        check_image(image)
        if (image.shape[1], image.shape[0]) != (camera.width, camera.height):
            raise ValueError(
                f"image is {image.shape[1]}x{image.shape[0]}, camera is {camera.width}x{camera.height}"
            )
        img, _ = resize_for(image, self.max_side)
        outs = self.session.run(self.output_names, {"image": _to_input(img)})
        n = self.num_levels
        feats, confs, cams = [], [], []
        for f, c in zip(outs[:n], outs[n:]):
            # (C, H, W) views of cell-major (H, W, C) arrays: bilinear sampling gathers one
            # point's C values in one read (``sampling._gather``)
            f = np.ascontiguousarray(np.asarray(f[0], dtype=np.float32).transpose(1, 2, 0))
            f = f.transpose(2, 0, 1)
            feats.append(f)
            confs.append(np.ascontiguousarray(c[0, 0], dtype=np.float32))
            cams.append(camera.scaled(f.shape[2] / camera.width, f.shape[1] / camera.height))
        return DenseFeatures(feats, confs, cams, self.strides)


class GlobalDescriptorNet:
    """The retrieval network. ``__call__(image (H, W, 3) uint8) -> (D,) float32``, unit norm."""

    def __init__(self, path: str | Path, num_threads: int = 2, max_side: int | None = 320):
        self.path = Path(path)
        self.session = _session(self.path, num_threads)
        self.max_side = max_side
        outs = [o.name for o in self.session.get_outputs()]
        if "descriptor" not in outs:
            raise ValueError(f"{self.path}: global descriptor model needs output 'descriptor', has {outs}")

    def __call__(self, image: np.ndarray) -> np.ndarray:
        check_image(image)
        img, _ = resize_for(image, self.max_side)
        (d,) = self.session.run(["descriptor"], {"image": _to_input(img)})
        d = np.asarray(d, dtype=np.float32).reshape(-1)
        n = float(np.linalg.norm(d))
        return d / n if n > 0 else d


def resolve_model(spec: str, kind: str) -> Path:
    """A model spec -> file path: an existing path / ``*.onnx`` as is, else a registry name."""
    p = Path(spec)
    if p.suffix == ".onnx" or p.exists():
        if not p.is_file():
            raise FileNotFoundError(f"{kind} model file not found: {p}")
        return p
    from cloudvision_vps.server.engine.registry import get_model_path

    return get_model_path(kind, spec)
