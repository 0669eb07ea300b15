"""Localization engine: retrieval, point selection, dense features, sparse initialisation,
Levenberg-Marquardt alignment and verification, with ``Localizer`` as the orchestrator.

Nothing heavy is imported here; ``from cloudvision_vps.server.engine import Localizer`` loads the
orchestrator lazily.
"""
from __future__ import annotations

__all__ = ["EngineConfig", "Localizer", "LocalizationResult", "PreparedMap", "Prior"]


def __getattr__(name: str):
    if name == "EngineConfig":
        from .config import EngineConfig

        return EngineConfig
    if name in ("LocalizationResult", "Prior"):
        from . import results

        return getattr(results, name)
    if name == "PreparedMap":
        from .prepared import PreparedMap

        return PreparedMap
    if name == "Localizer":
        from .pipeline import Localizer

        return Localizer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
