"""The one place that turns an EngineConfig into stage objects with plain arguments."""
from __future__ import annotations

from dataclasses import dataclass

from . import lm
from .config import Alignment, EngineConfig, Hypotheses, Retrieval
from .init import SparseInitializer
from .verify import Verifier


@dataclass(frozen=True)
class Stages:
    """What one query runs with: the config sections the orchestrator reads, and the stage
    objects built from the others."""

    retrieval: Retrieval
    hypotheses: Hypotheses
    alignment: Alignment
    lm_options: lm.LMOptions
    initializer: SparseInitializer | None   # None: no keypoints (use_sparse_init False)
    verifier: Verifier


def build_stages(config: EngineConfig) -> Stages:
    """The LM, the PnP solver and the verdict's thresholds are their modules' constants
    (``lm.LMOptions``, ``init.SparseInitializer``, ``verify``): no key reaches them."""
    k = config.keypoints
    initializer = keypoint_initializer(config) if k.use_sparse_init else None
    verifier = Verifier(min_confidence=config.verification.min_confidence)
    return Stages(config.retrieval, config.hypotheses, config.alignment, lm.LMOptions(),
                  initializer, verifier)


def keypoint_initializer(config: EngineConfig) -> SparseInitializer:
    """The keypoints and PnP: at ingest always (the cache does not depend on
    ``use_sparse_init``, so the switch can change per query), at query time when on."""
    k = config.keypoints
    return SparseInitializer(kind=k.detector, num_keypoints=k.num_keypoints,
                             max_side=k.keypoint_max_side)
