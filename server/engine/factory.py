"""The one place that turns an EngineConfig into stage objects with plain arguments."""
from __future__ import annotations

from dataclasses import dataclass

from . import lm
from .config import EngineConfig
from .init import SparseInitializer
from .verify import Verifier


@dataclass(frozen=True)
class Stages:
    num_references: int
    align_references: int
    prior_max_distance_m: float
    prior_max_angle_deg: float
    max_points: int
    levels: tuple[int, ...] | None
    lm_options: lm.LMOptions
    initializer: SparseInitializer | None
    use_reference_hypotheses: bool
    max_hypotheses: int
    early_accept_support: float
    levels_from_pnp: int
    min_hypotheses: int
    polish: bool
    reference_pan_deg: float
    reference_pan_step_deg: float
    reference_tries: int
    spread_below_support: float
    pnp_spread_seeds: int
    pnp_spread_m: float
    pnp_spread_step_m: float
    pnp_spread_max: int
    pnp_agree_m: float
    pnp_agree_deg: float
    pnp_pool_size: int
    pnp_pool_seeds: int
    pnp_pool_m: float
    pnp_pool_angle_deg: float
    pnp_pool_step_m: float
    deep_references: int
    bow_shortlist: int
    bow_references: bool
    anchor_weight: float
    spread_check: int
    early_accept_inliers: int
    anchor_scale_px: float
    anchor_threshold_px: float
    deep_places: int
    verifier: Verifier
    seed: int


def build_stages(config: EngineConfig) -> Stages:
    c = config
    lm_options = lm.LMOptions(
        loss=c.loss, loss_scale=c.loss_scale, max_iterations=c.lm_max_iterations,
        lambda_init=c.lm_lambda, step_tol_m=c.step_tol_m, step_tol_deg=c.step_tol_deg,
        min_points=c.min_points, margin=c.border_margin_px, max_shift_m=c.max_shift_m,
        max_shift_deg=c.max_shift_deg,
    )
    initializer = SparseInitializer(
        kind=c.keypoints, num_keypoints=c.num_keypoints, ratio=c.match_ratio,
        pnp_method=c.pnp_method, threshold_px=c.pnp_threshold_px, min_inliers=c.pnp_min_inliers,
        max_side=c.keypoint_max_side,
    ) if c.use_sparse_init else None
    verifier = Verifier(inlier_threshold=c.inlier_threshold, min_support=c.min_support,
                        min_confidence=c.min_confidence, sparse_fraction=c.sparse_fraction,
                        sparse_min_inliers=c.sparse_min_inliers, sparse_accept=c.sparse_accept,
                        sparse_min_support=c.sparse_min_support)
    return Stages(
        num_references=c.num_references, align_references=c.align_references,
        prior_max_distance_m=c.prior_max_distance_m,
        prior_max_angle_deg=c.prior_max_angle_deg, max_points=c.max_points, levels=c.levels,
        lm_options=lm_options, initializer=initializer,
        use_reference_hypotheses=c.use_reference_hypotheses, max_hypotheses=c.max_hypotheses,
        early_accept_support=c.early_accept_support, levels_from_pnp=c.levels_from_pnp,
        min_hypotheses=c.min_hypotheses, polish=c.polish, reference_pan_deg=c.reference_pan_deg,
        reference_pan_step_deg=c.reference_pan_step_deg, reference_tries=c.reference_tries, spread_below_support=c.spread_below_support, pnp_spread_seeds=c.pnp_spread_seeds,
        pnp_spread_m=c.pnp_spread_m, pnp_spread_step_m=c.pnp_spread_step_m,
        pnp_spread_max=c.pnp_spread_max, pnp_agree_m=c.pnp_agree_m, pnp_agree_deg=c.pnp_agree_deg,
        pnp_pool_size=c.pnp_pool_size, pnp_pool_seeds=c.pnp_pool_seeds, pnp_pool_m=c.pnp_pool_m,
        pnp_pool_angle_deg=c.pnp_pool_angle_deg, pnp_pool_step_m=c.pnp_pool_step_m,
        deep_references=c.deep_references, deep_places=c.deep_places, bow_shortlist=c.bow_shortlist,
        bow_references=c.bow_references, anchor_weight=c.anchor_weight, spread_check=c.spread_check,
        early_accept_inliers=c.early_accept_inliers,
        anchor_scale_px=c.anchor_scale_px, anchor_threshold_px=c.anchor_threshold_px,
        verifier=verifier, seed=c.seed,
    )


def keypoint_initializer(config: EngineConfig) -> SparseInitializer:
    """The keypoint extractor used at ingest (always built: the cache does not depend on
    ``use_sparse_init``, so the switch can change per query)."""
    return SparseInitializer(kind=config.keypoints, num_keypoints=config.num_keypoints,
                             max_side=config.keypoint_max_side)
