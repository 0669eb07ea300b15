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
    a, k, v = config.alignment, config.keypoints, config.verification
    lm_options = lm.LMOptions(loss=a.loss, loss_scale=a.loss_scale, max_iterations=a.lm_max_iterations)
    initializer = SparseInitializer(kind=k.detector, num_keypoints=k.num_keypoints,
                                    pnp_method=k.pnp_method, max_side=k.keypoint_max_side,
                                    ) if k.use_sparse_init else None
    verifier = Verifier(inlier_threshold=v.inlier_threshold, min_support=v.min_support,
                        min_confidence=v.min_confidence, sparse_fraction=v.sparse_fraction,
                        sparse_min_inliers=v.sparse_min_inliers, sparse_accept=v.sparse_accept,
                        sparse_min_support=v.sparse_min_support)
    return Stages(config.retrieval, config.hypotheses, a, lm_options, initializer, verifier)


def keypoint_initializer(config: EngineConfig) -> SparseInitializer:
    """The keypoint extractor used at ingest (always built: the cache does not depend on
    ``use_sparse_init``, so the switch can change per query)."""
    k = config.keypoints
    return SparseInitializer(kind=k.detector, num_keypoints=k.num_keypoints,
                             max_side=k.keypoint_max_side)
