"""Image retrieval for the baselines, and the *retrieval only* row.

Global descriptors, picked by name (``make_retriever``):

- ``engine``: the engine's own retrieval network (``GlobalDescriptorNet`` with the
  ``EngineConfig``'s model and ``retrieval_max_side``), so this row retrieves exactly what the
  engine rows retrieve;
- ``onnx``: the shipped global-descriptor model (``cloudvision_vps.server.engine.registry``, kind
  ``global_descriptor``; the one the engine uses): input ``image`` float32 (1, 3, H, W) RGB in
  [0, 1], output ``descriptor`` (1, D) L2-normalised;
- ``thumbnail``: "tiny images" (a 32 x 24 blurred grey thumbnail, zero-mean, unit-norm), which
  needs no model file (tests, or a checkout without the shipped weights).

Scores are cosine similarities; ``topk`` returns database indices best first.
"""
from __future__ import annotations

import logging
import time
from typing import Callable, Sequence

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .base import check_query, decode_image

log = logging.getLogger(__name__)


class Retriever:
    """Global descriptors of the database images and nearest-neighbour search over them."""

    def __init__(self, describe: Callable[[np.ndarray], np.ndarray], name: str):
        self._describe = describe
        self.name = name
        self._db: np.ndarray | None = None

    @property
    def fitted(self) -> bool:
        return self._db is not None

    def describe(self, image_rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (D,) float32 unit-norm descriptor."""
        d = np.asarray(self._describe(image_rgb), dtype=np.float32).reshape(-1)
        return d / max(float(np.linalg.norm(d)), 1e-12)

    def fit(self, images_rgb: Sequence[np.ndarray]) -> "Retriever":
        if not len(images_rgb):
            raise ValueError("retrieval needs at least one database image")
        self._db = np.stack([self.describe(im) for im in images_rgb])
        return self

    def topk(self, image_rgb: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """-> (indices (k',) int64, scores (k',) float32), best first, k' = min(k, M)."""
        if self._db is None:
            raise RuntimeError("call fit() with the database images first")
        s = self._db @ self.describe(image_rgb)
        idx = np.argsort(-s, kind="stable")[: max(1, k)]
        return idx.astype(np.int64), s[idx]


def thumbnail_descriptor(image_rgb: np.ndarray, size: tuple[int, int] = (32, 24)) -> np.ndarray:
    """(H, W, 3) uint8 -> (w * h,) float32 zero-mean unit-norm grey thumbnail."""
    import cv2

    g = cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)
    g = cv2.GaussianBlur(g, (0, 0), sigmaX=max(g.shape) / (4 * size[0]))
    t = cv2.resize(g, size, interpolation=cv2.INTER_AREA).reshape(-1)
    t -= t.mean()
    return t / max(float(np.linalg.norm(t)), 1e-12)


def onnx_describer(model_name: str = "default", max_side: int = 640) -> Callable[[np.ndarray], np.ndarray]:
    """A describe function running the shipped global-descriptor ONNX model on the CPU."""
    import cv2
    import onnxruntime as ort

    from cloudvision_vps.server.engine.registry import get_model_path

    path = get_model_path("global_descriptor", model_name)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    in_name = sess.get_inputs()[0].name
    out_names = [o.name for o in sess.get_outputs()]
    out_name = "descriptor" if "descriptor" in out_names else out_names[0]

    def describe(image_rgb: np.ndarray) -> np.ndarray:
        img = image_rgb
        s = max_side / max(img.shape[:2])
        if s < 1:
            img = cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)),
                             interpolation=cv2.INTER_AREA)
        x = (img.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        return sess.run([out_name], {in_name: np.ascontiguousarray(x)})[0]

    return describe


RETRIEVERS = ("engine", "onnx", "thumbnail")


def engine_describer(engine_options: dict | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """The engine's retrieval network, configured like ``EngineConfig.from_dict(engine_options)``."""
    from cloudvision_vps.server.engine import EngineConfig
    from cloudvision_vps.server.engine.networks import GlobalDescriptorNet, resolve_model

    c = EngineConfig.from_dict(engine_options or {})
    return GlobalDescriptorNet(resolve_model(c.global_descriptor, "global_descriptor"),
                               c.num_threads, c.retrieval_max_side)


def make_retriever(name: str = "auto", engine_options: dict | None = None) -> Retriever:
    """``engine`` | ``onnx`` | ``thumbnail`` | ``auto`` (the first of these that loads)."""
    if name == "auto":
        for candidate in ("engine", "onnx"):
            try:
                return make_retriever(candidate, engine_options)
            except (LookupError, ImportError, FileNotFoundError) as exc:
                log.warning("%s retrieval unavailable (%s)", candidate, exc)
        log.warning("retrieval falls back to thumbnails")
        return make_retriever("thumbnail")
    if name == "engine":
        return Retriever(engine_describer(engine_options), "engine")
    if name == "onnx":
        return Retriever(onnx_describer(), "onnx")
    if name == "thumbnail":
        return Retriever(thumbnail_descriptor, "thumbnail")
    raise ValueError(f"unknown retriever {name!r}; valid: auto, {', '.join(RETRIEVERS)}")


class RetrievalOnly:
    """The *retrieval only* row: the pose of the top-1 retrieved database image."""

    key = "retrieval"
    label = "retrieval only"
    map_points = None

    def __init__(self, names: Sequence[str], poses: Sequence[Pose], retriever: Retriever):
        if len(names) != len(poses) or not names:
            raise ValueError("need one pose per database image name, and at least one image")
        self.names, self.poses, self.retriever = list(names), list(poses), retriever

    @classmethod
    def from_map(cls, map_data, retriever: Retriever, images_rgb: Sequence[np.ndarray] | None = None):
        """Index the map's database images (decoded here unless ``images_rgb`` is given)."""
        imgs = images_rgb if images_rgb is not None else [
            decode_image(im.data, f"map image {im.name}") for im in map_data.images]
        if not retriever.fitted:
            retriever.fit(imgs)
        return cls([im.name for im in map_data.images], [im.T_map_cam for im in map_data.images], retriever)

    def localize(self, image_rgb: np.ndarray, camera: Camera) -> tuple[Pose | None, dict]:
        check_query(image_rgb, camera)
        t0 = time.perf_counter()
        idx, scores = self.retriever.topk(image_rgb, 1)
        i = int(idx[0])
        return self.poses[i], {
            "references": [self.names[i]], "score": float(scores[0]),
            "timings_ms": {"retrieval": 1e3 * (time.perf_counter() - t0)},
        }
