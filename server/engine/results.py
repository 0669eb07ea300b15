"""Value types at the engine boundary: the prior and the localization result."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cloudvision_vps.geometry import Pose

LOCALIZED = "localized"
NOT_LOCALIZED = "not_localized"


@dataclass(frozen=True)
class Prior:
    """A pose prior: ``T_map_cam`` with isotropic sigmas, or a (6, 6) covariance over
    (x, y, z, rot_x, rot_y, rot_z) (left perturbation). With a prior, retrieval is skipped."""

    T_map_cam: Pose
    sigma_t_m: float = 1.0
    sigma_r_deg: float = 10.0
    covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.T_map_cam, Pose):
            raise ValueError(f"Prior.T_map_cam must be a Pose, got {type(self.T_map_cam).__name__}")
        if self.covariance is not None:
            c = np.asarray(self.covariance, dtype=np.float64)
            if c.shape != (6, 6) or not np.all(np.isfinite(c)):
                raise ValueError(f"Prior.covariance must be a finite (6, 6) matrix, got {c.shape}")
            object.__setattr__(self, "covariance", c)
            t = float(np.sqrt(max(np.trace(c[:3, :3]) / 3, 0.0)))
            r = float(np.degrees(np.sqrt(max(np.trace(c[3:, 3:]) / 3, 0.0))))
            object.__setattr__(self, "sigma_t_m", t)
            object.__setattr__(self, "sigma_r_deg", r)
        if not (self.sigma_t_m >= 0 and self.sigma_r_deg >= 0):
            raise ValueError("Prior sigmas must be >= 0")


@dataclass(frozen=True)
class LocalizationResult:
    """``status`` "localized" | "not_localized"; ``T_map_cam`` (None when not localized);
    ``covariance`` (6, 6) of the error ``delta`` = (x, y, z, rot_x, rot_y, rot_z) with
    ``T_true = exp(delta) T_map_cam`` (SE(3) left perturbation, map-frame axes, metres,
    radians), calibrated (engine README, "Covariance"); ``confidence``: the probability that
    the pose is within (``calibration.CORRECT_M``, ``calibration.CORRECT_DEG``) of the truth
    (engine README, "Confidence"), also when not localized; ``references``: names of the
    database images used; ``num_points`` aligned; ``timings_ms`` per stage; ``message``;
    ``T_map_cam_alternative``: with a localized pose whose verdict was ambiguous (another place
    as well supported, the confidence capped at ``verify.AMBIGUOUS_CONFIDENCE``: only a request
    with a ``min_confidence`` at or below it gets such a pose), that other place's pose; else None."""

    status: str
    T_map_cam: Pose | None
    covariance: np.ndarray | None
    confidence: float
    references: list[str]
    num_points: int
    timings_ms: dict[str, float]
    message: str
    details: dict = field(default_factory=dict, repr=False)
    T_map_cam_alternative: Pose | None = None

    @property
    def localized(self) -> bool:
        return self.status == LOCALIZED
