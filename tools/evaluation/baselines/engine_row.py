"""The rows that run the CloudVision engine: *ours (LiDAR map)*, *ours (raw scans)* and
*dense alignment on an SfM map* (the same engine on the triangulated map)."""
from __future__ import annotations

import logging
import time

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .base import check_query

log = logging.getLogger(__name__)

LABELS = {
    "ours": "ours (LiDAR map)",
    "raw": "ours (raw scans)",
    "sfm": "dense alignment on an SfM map",
}


def make_engine(options: dict | None = None):
    """A ``Localizer`` from ``EngineConfig.from_dict(options)`` (models load here)."""
    from cloudvision_vps.server.engine import EngineConfig, Localizer

    return Localizer.from_config(EngineConfig.from_dict(options or {}))


class EngineRow:
    """One map prepared by the engine; ``localize`` is one engine query."""

    def __init__(self, key: str, engine, map_data, label: str | None = None):
        if key not in LABELS and label is None:
            raise ValueError(f"unknown engine row {key!r}; valid: {', '.join(LABELS)}")
        self.key, self.label = key, label or LABELS[key]
        self.engine = engine
        self.map_points = int(map_data.num_points)
        t0 = time.perf_counter()
        self.prepared = engine.prepare_map(map_data)
        self.ingest_s = time.perf_counter() - t0
        log.info("%s: map prepared in %.1f s (%d points)", self.label, self.ingest_s, self.map_points)

    def localize(self, image_rgb: np.ndarray, camera: Camera) -> tuple[Pose | None, dict]:
        check_query(image_rgb, camera)
        res = self.engine.localize(self.prepared, image_rgb, camera)
        T = res.T_map_cam if res.status == "localized" else None
        info = {
            "status": res.status,
            "references": list(res.references),
            "num_points": int(res.num_points),
            "confidence": float(res.confidence),
            "timings_ms": dict(res.timings_ms),
        }
        if res.message:
            info["message"] = res.message
        return T, info
