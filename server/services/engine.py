"""What the service needs from the localization engine, and the default factory.

The service talks to an ``Engine`` (the protocol below) so tests can inject a test double
through ``create_app(settings, engine_factory=...)``. ``real_engine_factory`` adapts the engine
of ``cloudvision_vps.server.engine`` (docs/ARCHITECTURE.md "Engine") to it.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

logger = logging.getLogger(__name__)

Progress = Callable[..., None]


@dataclass(frozen=True)
class PriorSpec:
    """A pose prior from the request: ``T_map_cam`` with isotropic sigmas."""

    T_map_cam: Pose
    sigma_t_m: float
    sigma_r_deg: float


class Engine(Protocol):
    def prepare_map(self, map_data: Any, progress: Progress | None = None) -> Any:
        """MapData -> a prepared map with ``save(folder)``."""

    def load_prepared(self, folder: Path) -> Any:
        """The prepared map saved in ``folder``."""

    def localize(self, prepared: Any, image_rgb: np.ndarray, camera: Camera,
                 prior: PriorSpec | None = None, options: dict | None = None) -> Any:
        """(H, W, 3) uint8 RGB image -> LocalizationResult (see the architecture page)."""

    def prepared_nbytes(self, prepared: Any, folder: Path) -> int:
        """Estimated memory of a loaded prepared map."""


EngineFactory = Callable[[Any], Engine]


class RealEngine:
    """``cloudvision_vps.server.engine.Localizer`` behind the ``Engine`` protocol."""

    # API option name -> EngineConfig key (options are per-query config overrides)
    OPTION_KEYS = {"top_k": "num_references"}

    def __init__(self, engine_options: dict):
        from cloudvision_vps.server.engine import Localizer  # heavy: onnxruntime, faiss

        self.localizer = Localizer.from_config(dict(engine_options))

    def prepare_map(self, map_data, progress=None):
        return self.localizer.prepare_map(map_data, progress=progress)

    def load_prepared(self, folder: Path):
        """The prepared map, checked against this engine's models: one prepared with another
        dense model (an upgrade changed the default) raises, and the map is reported
        unhealthy with the reason instead of failing every query."""
        from cloudvision_vps.server.engine import PreparedMap

        prepared = PreparedMap.load(folder)
        try:
            self.localizer.check_compatible(prepared)
        except ValueError as exc:
            raise ValueError(f"{exc} (upload the map again to prepare it for this server)") from None
        return prepared

    def localize(self, prepared, image_rgb, camera, prior=None, options=None):
        engine_prior = None
        if prior is not None:
            from cloudvision_vps.server.engine import Prior

            engine_prior = Prior(T_map_cam=prior.T_map_cam, sigma_t_m=prior.sigma_t_m,
                                 sigma_r_deg=prior.sigma_r_deg)
        engine_options = {self.OPTION_KEYS.get(k, k): v for k, v in (options or {}).items()}
        return self.localizer.localize(prepared, image_rgb, camera, prior=engine_prior,
                                       options=engine_options or None)

    def prepared_nbytes(self, prepared, folder: Path) -> int:
        return _nbytes(prepared, folder)


def _nbytes(prepared: Any, folder: Path) -> int:
    n = getattr(prepared, "nbytes", None)
    if isinstance(n, (int, np.integer)) and n > 0:
        return int(n)
    from cloudvision_vps.mapstore.store import folder_size

    return folder_size(folder)  # the artefacts on disk: a fair estimate of the arrays


def engine_options(settings) -> dict:
    """The engine's config from the settings. With several server processes (``workers``) and
    no ``num_threads`` set, each engine gets its share of the cores (at least 1): two
    processes x one onnxruntime thread reached 0.94 of the CPU bound on 2 cores, one process
    x two threads 0.58 (docs/PERFORMANCE.md, 2026-12-17)."""
    options = dict(settings.engine)
    models = options.get("models")
    chosen = "num_threads" in options or (isinstance(models, dict) and "num_threads" in models)
    if settings.workers > 1 and not chosen:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        options["num_threads"] = max(1, (cores or 1) // settings.workers)
    return options


def real_engine_factory(settings) -> Engine:
    return RealEngine(engine_options(settings))
