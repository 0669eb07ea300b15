"""Test doubles and data for the service tests: a fake engine and tiny map archives."""
from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

KEYS = {
    "robot": "robot-key-0123456789abcdef",
    "scout": "scout-key-0123456789abcdef",
    "admin": "admin-key-0123456789abcdef",
}
API_KEYS = {v: k for k, v in KEYS.items()}
CAMERA = Camera.pinhole(64, 48, 50.0, 50.0, 31.5, 23.5)


def encode_png(image_rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image_rgb[..., ::-1])
    assert ok
    return buf.tobytes()


def query_image(width: int = 64, height: int = 48, value: int = 128) -> bytes:
    rng = np.random.default_rng(value)
    img = rng.integers(0, 255, (height, width, 3), dtype=np.uint8) if value else np.zeros(
        (height, width, 3), np.uint8)
    return encode_png(img)


def make_archive(folder: Path, name: str = "tiny", num_images: int = 3) -> Path:
    """A valid map archive with a few points and images; -> path of the .zip."""
    from cloudvision_vps.mapstore.format import DatabaseImage, MapData, pack_map, write_map

    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (50, 3)).astype(np.float32) + np.float32([0, 0, 4])
    images = [
        DatabaseImage(name=f"{i:06d}.png", camera=CAMERA,
                      T_map_cam=Pose(np.eye(3), [0.1 * i, 0.0, 0.0]),
                      data=query_image(value=i + 1), timestamp=float(i))
        for i in range(num_images)
    ]
    indptr = np.arange(0, 10 * (num_images + 1), 10, dtype=np.int64)
    indices = np.concatenate([np.arange(10, dtype=np.int32) + i for i in range(num_images)])
    m = MapData(points=points, images=images, covis_indptr=indptr,
                covis_indices=indices.astype(np.int32), metadata={"source": "test"})
    folder.mkdir(parents=True, exist_ok=True)
    write_map(m, folder / f"{name}-map")
    return pack_map(folder / f"{name}-map", folder / f"{name}.zip")


@dataclass
class FakePrepared:
    names: list[str]
    poses: list[list[float]]

    def save(self, folder: Path) -> None:
        Path(folder).mkdir()  # like PreparedMap.save: the folder must not exist
        (Path(folder) / "fake.json").write_text(json.dumps({"names": self.names,
                                                            "poses": self.poses}))


@dataclass
class FakeResult:
    status: str
    T_map_cam: Pose | None
    covariance: np.ndarray | None
    confidence: float
    references: list[str]
    num_points: int
    timings_ms: dict
    message: str = ""


@dataclass
class FakeEngine:
    """Localizes any non-black image at the first database image's pose; a black image is
    not localized. ``gate`` (an Event) makes localize wait, to test back-pressure;
    ``fail_prepare`` makes ingest fail inside the engine."""

    gate: threading.Event | None = None
    prepare_gate: threading.Event | None = None
    fail_prepare: bool = False
    fail_localize: bool = False
    calls: list = field(default_factory=list)
    prepared_loads: int = 0

    def prepare_map(self, map_data, progress=None):
        if progress:
            progress(1, 2)
        if self.prepare_gate is not None:
            assert self.prepare_gate.wait(10)
        if self.fail_prepare:
            raise RuntimeError("engine exploded")
        return FakePrepared([im.name for im in map_data.images],
                            [list(map(float, im.T_map_cam.t)) for im in map_data.images])

    def load_prepared(self, folder: Path):
        self.prepared_loads += 1
        doc = json.loads((Path(folder) / "fake.json").read_text())
        return FakePrepared(doc["names"], doc["poses"])

    def prepared_nbytes(self, prepared, folder) -> int:
        return 1000

    def localize(self, prepared, image_rgb, camera, prior=None, options=None):
        assert image_rgb.dtype == np.uint8 and image_rgb.shape == (camera.height, camera.width, 3)
        self.calls.append({"prior": prior, "options": options, "camera": camera})
        # the real dense net scales the camera to each feature map (unequal factors)
        for stride in (4, 8, 16):
            fw, fh = -(-camera.width // stride), -(-camera.height // stride)
            camera.scaled(fw / camera.width, fh / camera.height)
        if self.gate is not None:
            assert self.gate.wait(10)
        if self.fail_localize:
            raise RuntimeError("engine bug")
        timings = {"retrieve": 1.0, "extract": 2.0, "init": 0.5, "select": 0.5, "align": 3.0,
                   "verify": 0.5, "total": 8.0}
        if image_rgb.max() == 0:
            return FakeResult("not_localized", None, None, 0.0, [], 0, timings, "dark image")
        T = Pose(np.eye(3), prepared.poses[0])
        return FakeResult("localized", T, np.eye(6) * 1e-4, 0.9, prepared.names[:2], 321,
                          timings)
