"""Engine configuration: one frozen dataclass with documented defaults.

``EngineConfig.from_dict`` rejects unknown keys with the list of valid ones. The stage
classes never see this object: ``pipeline.build_stages`` unpacks it into plain arguments.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from . import calibration

LOSSES = ("squared", "cauchy", "barron0", "huber")
INDEX_TYPES = ("flat", "ivfpq")
KEYPOINTS = ("orb", "sift")
PNP_METHODS = ("poselib", "usac_fast", "magsac", "usac_default", "ransac")  # server.engine.pnp


@dataclass(frozen=True)
class EngineConfig:
    # --- models (registry name or path to an .onnx file) and runtime
    dense_features: str = "default"       # dense feature model (kind "dense_features")
    global_descriptor: str = "default"    # retrieval model (kind "global_descriptor")
    num_threads: int = 2                  # onnxruntime intra-op threads per session (CNN: 27 vs 44 ms on 2 free cores)
    dense_max_side: int | None = 480      # resize images so max(W, H) <= this before the dense net
    retrieval_max_side: int | None = 320  # same for the global descriptor net
    # --- retrieval
    num_references: int = 15              # top-k database images per query (PnP candidates, lazily)
    align_references: int = 2             # database images nearest a hypothesis whose points align
    bow_size: int = 1024                  # keypoint vocabulary trained at ingest (0: none) ...
    bow_shortlist: int = 100              # ... re-ranks this many of the global descriptor's best (0: off) ...
    bow_references: bool = False          # ... for the references too (False: only the deeper fallback ranks)
    index_type: str = "flat"              # "flat" (exact inner product) or "ivfpq" (large maps)
    ivf_nlist: int = 64                   # IVF cells (ivfpq only)
    pq_m: int = 16                        # PQ sub-quantisers (ivfpq only)
    prior_max_distance_m: float = 5.0     # with a prior: references within this distance ...
    prior_max_angle_deg: float = 60.0     # ... and viewing-direction angle of the prior pose
    # --- point selection
    max_points_per_image: int = 3000      # cached reference points per database image (ingest)
    max_points: int = 1024                # points aligned per query (after dedupe)
    levels: tuple[int, ...] | None = None # feature levels to use (None: all), any order
    # --- dense alignment (Levenberg-Marquardt)
    loss: str = "barron0"                 # robust loss on squared feature residual norms
    loss_scale: float = 0.1               # its scale (PixLoc: 0.1)
    lm_max_iterations: int = 30           # per level
    lm_lambda: float = 1e-2               # initial damping (relative to diag(H))
    step_tol_m: float = 0.005             # converged when the step is below both ...
    step_tol_deg: float = 0.05            # ... of these
    min_points: int = 10                  # fewer valid points: failure
    border_margin_px: float = 2.0         # points this close to a feature map border are masked
    max_shift_m: float = 3.0              # moving farther than this from the start = divergence
    max_shift_deg: float = 90.0
    # --- wide-basin initialisation (sparse keypoints + PnP)
    use_sparse_init: bool = True          # PnP-RANSAC on keypoint matches before LM
    keypoints: str = "sift"               # "sift" (robust on smooth texture) or "orb" (fast)
    num_keypoints: int = 1000             # per image
    keypoint_max_side: int | None = 320   # detect on the image resized to this max side
    match_ratio: float = 0.85             # Lowe ratio test
    pnp_method: str = "poselib"           # PoseLib LO-RANSAC + refinement (server.engine.pnp; bench/README.md: as accurate as OpenCV "magsac" on tum-fr1-rpy / 7-Scenes, 60-150x less time per call); OpenCV: "magsac", "usac_fast", "usac_default", "ransac"
    pnp_threshold_px: float = 4.0         # RANSAC reprojection threshold
    pnp_min_inliers: int = 12
    anchor_weight: float = 0.1            # keypoint matches consistent with a PnP start join its LM (all but the finest level) with this weight each ...
    anchor_scale_px: float = 2.0          # ... a Cauchy loss of this scale (px) ...
    anchor_threshold_px: float = 8.0      # ... those within this of the start (0 weight: dense alone)
    levels_from_pnp: int = 2              # finest levels aligned from a PnP start (all: coarse too)
    pnp_spread_seeds: int = 2             # PnP also against map images spread around the best ...
    pnp_spread_m: float = 3.0             # ... this many retrieved ones, within this radius ...
    pnp_spread_step_m: float = 0.4        # ... at least this far from each other (aliasing corridors)
    pnp_spread_max: int = 8               # ... at most this many (0: retrieved references only) ...
    spread_below_support: float = 0.9     # ... while the best support is below this (1.01: always) and
    spread_check: int = 5                 # ... these best references lie at more than one place (0: any case),
                                          #     or whenever the support is below early_accept_support
    pnp_pool_size: int = 8                # wide baseline: matches of this many images of one place pooled (1: off) ...
    pnp_pool_seeds: int = 3               # ... for this many distinct retrieved places ...
    pnp_pool_m: float = 1.5               # ... (seeds this far apart; the images within this of a seed ...
    pnp_pool_angle_deg: float = 45.0      # ... and this angle of its axis ...
    pnp_pool_step_m: float = 0.2          # ... at least this far from each other), while support < early_accept
    deep_references: int = 60             # retrieval ranks down to this are pooled too when nothing is supported ...
    deep_places: int = 12                 # ... at most this many places of them (deep_references <= num_references: off)
    pnp_agree_m: float = 0.1              # PnP poses this close are one hypothesis ...
    pnp_agree_deg: float = 2.0            # ... (the one with most inliers represents them)
    # --- hypotheses and verdict
    use_reference_hypotheses: bool = True # also start LM from the retrieved references' poses ...
    reference_pan_deg: float = 7.5        # ... and from them turned about their y axis up to this ...
    reference_pan_step_deg: float = 7.5   # ... in these steps (0: no pan); pre-scored on the
    reference_tries: int = 3              # coarsest level, this many of them aligned
    max_hypotheses: int = 8
    early_accept_support: float = 0.5     # stop trying hypotheses once one has this support ...
    early_accept_inliers: int = 40        # ... or has min_support and this many keypoint inliers (0: off) ...
    min_hypotheses: int = 2               # ... and at least this many of its tier (PnP) were aligned
    polish: bool = True                   # re-align the best on the references nearest to it
    inlier_threshold: float = 0.5         # squared feature residual norm counted as support
    min_support: float = 0.3              # fraction of points with low residual to accept
    min_confidence: float = calibration.MIN_CONFIDENCE  # P(within 25 cm, 5 deg) below this: not_localized (per request: safety vs recall)
    sparse_fraction: float = 0.3          # results with fewer keypoint inliers than this x the most are out ...
    sparse_min_inliers: int = 8           # ... when the most is at least this
    sparse_accept: int = 20               # keypoint inliers that accept a pose below min_support ...
    sparse_min_support: float = 0.2       # ... if its support is at least this (wide baselines; 0.1 let an aliased pose with support 0.13 in)
    seed: int = 0                         # for point subsampling

    def __post_init__(self) -> None:
        checks = {
            "loss": (self.loss, LOSSES),
            "index_type": (self.index_type, INDEX_TYPES),
            "keypoints": (self.keypoints, KEYPOINTS),
            "pnp_method": (self.pnp_method, PNP_METHODS),
        }
        for key, (value, valid) in checks.items():
            if value not in valid:
                raise ValueError(f"EngineConfig.{key}: {value!r} is not one of {list(valid)}")
        positive = (
            "num_threads", "num_references", "align_references", "max_points_per_image", "max_points",
            "lm_max_iterations", "min_points", "num_keypoints", "max_hypotheses", "levels_from_pnp",
            "ivf_nlist", "pq_m", "min_hypotheses", "pnp_spread_seeds", "reference_tries",
            "pnp_pool_size", "pnp_pool_seeds", "deep_places",
        )
        for key in positive:
            if int(getattr(self, key)) < 1:
                raise ValueError(f"EngineConfig.{key} must be >= 1, got {getattr(self, key)!r}")
        for key in ("loss_scale", "lm_lambda", "step_tol_m", "step_tol_deg", "pnp_threshold_px",
                    "pnp_spread_m", "pnp_spread_step_m", "pnp_agree_m", "pnp_agree_deg",
                    "pnp_pool_m", "pnp_pool_angle_deg", "pnp_pool_step_m"):
            if not float(getattr(self, key)) > 0:
                raise ValueError(f"EngineConfig.{key} must be > 0, got {getattr(self, key)!r}")
        if not 0.0 <= float(self.min_confidence) <= 1.0:
            raise ValueError(f"EngineConfig.min_confidence must be in [0, 1], got {self.min_confidence!r}")
        for key in ("deep_references", "sparse_min_inliers", "sparse_accept", "bow_size", "bow_shortlist",
                    "spread_check", "early_accept_inliers"):
            if int(getattr(self, key)) < 0:
                raise ValueError(f"EngineConfig.{key} must be >= 0, got {getattr(self, key)!r}")
        if 0 < int(self.bow_size) < 16:
            raise ValueError(f"EngineConfig.bow_size must be 0 (none) or >= 16, got {self.bow_size!r}")
        if self.levels is not None:
            object.__setattr__(self, "levels", tuple(int(x) for x in self.levels))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "EngineConfig":
        """From a plain mapping; unknown keys raise ValueError listing the valid ones."""
        d = dict(d or {})
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(valid))
        if unknown:
            raise ValueError(f"unknown engine option(s) {unknown}; valid: {valid}")
        return cls(**d)

    def replace(self, **changes: Any) -> "EngineConfig":
        """A copy with ``changes`` (unknown keys raise like ``from_dict``)."""
        return type(self).from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

