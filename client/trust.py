"""Test each fix against the robot's odometry before a filter trusts it.

The server's ``confidence`` cannot remove a place that repeats exactly: a corridor whose doors
repeat every metre can give a pose one period off at confidence 1.0 (docs/api.md,
"Localization"). Between two queries the robot's odometry knows how far it moved; a fix that
disagrees with it by more than both can err is an alias (or the odometry slipped). ``FixGate``
is that test, as a robot-side filter's measurement gate (robot_localization's
``*_rejection_threshold``) would do it, with a start-up and a recovery rule::

    gate = FixGate()                                   # OdometryNoise() defaults
    result = client.localize(map_id, image, camera)
    decision = gate.check(result, T_odom_cam)          # the odometry pose at the image's time
    if decision.accepted:                              # decision.T_map_cam: the pose accepted
        ekf.update(dataclasses.replace(result, T_map_cam=decision.T_map_cam).to_ros(frame_id="map"))

The innovation of a fix is ``δ = log(T_fix · T_pred⁻¹)``, the left perturbation (map frame,
translation then rotation, as the fix's covariance), where ``T_pred = T_anchor ·
(T_odom_anchor⁻¹ · T_odom_now)`` carries the last accepted fix (the *anchor*) by the odometry.
Its covariance is the fix's, plus the anchor's, plus the odometry's drift over the motion
(``OdometryNoise``: a floor plus a share of the distance travelled and of the angle turned, in
the camera frame, moved to the map frame by the adjoint). A fix is consistent when
``δᵀ Σ⁻¹ δ <= max_nees`` (chi-square, 6 degrees of freedom, 99.9 %: 22.46).

- **Start-up**: with no anchor, a fix is held until the next one agrees with it through the
  odometry (``confirm`` fixes in a row, 2 by default): an alias and the truth rarely follow
  each other with the right motion; then the newest becomes the anchor and is accepted.
- **Recovery**: ``switch_after`` rejected fixes in a row that agree with each other (5 by
  default) replace the anchor: the anchor was the wrong one, or the robot was carried. An
  alias seen that many times in a row wins too; raise it where that is likelier.
- **Ambiguous fixes**: a result with ``T_map_cam_alternative`` (the server found two places
  as well supported, and the request asked for such poses with ``min_confidence`` <= 0.5) is
  tested with both poses once anchored: whichever the odometry agrees with is accepted (reason
  "alternative" when it is the other place; ``GateDecision.T_map_cam`` says which pose to give
  the filter, with the result's covariance). Held at start-up and never counted towards the
  recovery: an ambiguous fix cannot start or move the anchor on its own.

Only geometry and numpy: this module runs on the robot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cloudvision_vps.geometry import Pose

#: chi-square quantile of 6 degrees of freedom at 99.9 %
NEES_6DOF_999 = 22.458


@dataclass(frozen=True)
class OdometryNoise:
    """1-sigma drift of the robot's odometry between two fixes, per axis, in the camera frame:
    ``floor + share x motion``. Wheel odometry of an indoor robot drifts 1-5 % of the distance
    and ~1 degree per metre; the floors cover the time-stamp mismatch of the two sources."""

    t_floor_m: float = 0.02
    t_per_m: float = 0.05          # of the distance travelled
    r_floor_deg: float = 1.0
    r_per_m_deg: float = 2.0       # per metre travelled
    r_per_deg: float = 0.05        # of the angle turned

    def __post_init__(self) -> None:
        for name in ("t_floor_m", "t_per_m", "r_floor_deg", "r_per_m_deg", "r_per_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"OdometryNoise.{name} must be finite and >= 0, got {value}")
        if self.t_floor_m <= 0 or self.r_floor_deg <= 0:
            raise ValueError("OdometryNoise floors must be > 0 (a covariance must be invertible)")

    def covariance(self, T_motion: Pose) -> np.ndarray:
        """(6, 6) covariance of a right perturbation of the relative motion ``T_motion``
        (camera at the anchor -> camera now): isotropic translation and rotation."""
        dist = float(np.linalg.norm(T_motion.t))
        turned = math.degrees(float(np.linalg.norm(T_motion.log()[3:])))
        s_t = self.t_floor_m + self.t_per_m * dist
        s_r = math.radians(self.r_floor_deg + self.r_per_m_deg * dist + self.r_per_deg * turned)
        return np.diag([s_t * s_t] * 3 + [s_r * s_r] * 3)


@dataclass(frozen=True)
class GateDecision:
    """``accepted``: pass the fix to the filter. ``reason``: "consistent", "confirmed" (the
    start-up's agreeing fixes), "relocalized" (the recovery rule), "alternative" (the other
    place of an ambiguous fix agrees), "unconfirmed" (held at start-up), "inconsistent",
    "ambiguous" (neither place of an ambiguous fix agrees, or no anchor yet), "no fix".
    ``nees``: the innovation's δᵀ Σ⁻¹ δ against the anchor (None without one); ``jump_m`` /
    ``jump_deg``: how far the fix is from the prediction; ``T_map_cam``: the pose accepted
    (None when not)."""

    accepted: bool
    reason: str
    nees: float | None = None
    jump_m: float | None = None
    jump_deg: float | None = None
    T_map_cam: Pose | None = None


@dataclass
class _Fix:
    T_map_cam: Pose
    covariance: np.ndarray
    T_odom_cam: Pose


def _covariance(cov, name: str) -> np.ndarray:
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6) or not np.all(np.isfinite(c)):
        raise ValueError(f"{name} must be a finite (6, 6) covariance, got shape {c.shape}")
    return 0.5 * (c + c.T)


@dataclass
class FixGate:
    """Accepts a localization fix only when it agrees with the odometry (module docstring).
    One gate per robot and map; ``reset()`` when the robot changes map."""

    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    max_nees: float = NEES_6DOF_999
    confirm: int = 2
    switch_after: int = 5
    _anchor: _Fix | None = field(default=None, init=False, repr=False)
    _held: list = field(default_factory=list, init=False, repr=False)  # unconfirmed / rejected chain

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_nees) and self.max_nees > 0):
            raise ValueError(f"max_nees must be > 0, got {self.max_nees}")
        if self.confirm < 1 or self.switch_after < 1:
            raise ValueError("confirm and switch_after must be >= 1")

    @property
    def anchored(self) -> bool:
        """Whether a fix has been accepted (the gate tests against it)."""
        return self._anchor is not None

    def reset(self) -> None:
        self._anchor, self._held = None, []

    def check(self, result, T_odom_cam: Pose) -> GateDecision:
        """A ``LocalizationResult`` (not localized: "no fix", nothing changes) and the
        odometry's camera pose at the image's time."""
        if not getattr(result, "localized", False):
            return GateDecision(False, "no fix")
        cov = result.covariance  # None when the engine could not estimate it: odometry's only
        cov = np.zeros((6, 6)) if cov is None else cov
        alternative = getattr(result, "T_map_cam_alternative", None)
        if alternative is None:
            return self.check_pose(result.T_map_cam, cov, T_odom_cam)
        if not isinstance(T_odom_cam, Pose):
            raise ValueError("T_odom_cam must be a Pose")
        if self._anchor is None:  # two places: the anchor must come from an unambiguous fix
            return GateDecision(False, "ambiguous")
        cov, best = _covariance(cov, "covariance"), None
        for reason, T in (("consistent", result.T_map_cam), ("alternative", alternative)):
            fix = _Fix(T, cov, T_odom_cam)
            nees, jump_m, jump_deg = self.innovation(self._anchor, fix)
            if nees <= self.max_nees and (best is None or nees < best[1]):
                best = (fix, nees, jump_m, jump_deg, reason)
        if best is None:
            return GateDecision(False, "ambiguous")
        fix, nees, jump_m, jump_deg, reason = best
        self._anchor, self._held = fix, []
        return GateDecision(True, reason, nees, jump_m, jump_deg, fix.T_map_cam)

    def check_pose(self, T_map_cam: Pose, covariance, T_odom_cam: Pose) -> GateDecision:
        """The same for a bare pose and its (6, 6) left-perturbation covariance."""
        if not isinstance(T_map_cam, Pose) or not isinstance(T_odom_cam, Pose):
            raise ValueError("T_map_cam and T_odom_cam must be Pose")
        fix = _Fix(T_map_cam, _covariance(covariance, "covariance"), T_odom_cam)
        if self._anchor is None:
            return self._start_up(fix)
        nees, jump_m, jump_deg = self.innovation(self._anchor, fix)
        if nees <= self.max_nees:
            self._anchor, self._held = fix, []
            return GateDecision(True, "consistent", nees, jump_m, jump_deg, T_map_cam)
        if self._hold(fix) >= self.switch_after:
            self._anchor, self._held = fix, []
            return GateDecision(True, "relocalized", nees, jump_m, jump_deg, T_map_cam)
        return GateDecision(False, "inconsistent", nees, jump_m, jump_deg)

    def _start_up(self, fix: _Fix) -> GateDecision:
        if self._hold(fix) >= self.confirm:
            self._anchor, self._held = fix, []
            return GateDecision(True, "confirmed", T_map_cam=fix.T_map_cam)
        return GateDecision(False, "unconfirmed")

    def _hold(self, fix: _Fix) -> int:
        """Add ``fix`` to the chain of held fixes if it agrees with the last of them, else
        start a new chain with it -> the chain's length."""
        if self._held and self.innovation(self._held[-1], fix)[0] <= self.max_nees:
            self._held.append(fix)
        else:
            self._held = [fix]
        return len(self._held)

    def innovation(self, anchor: _Fix, fix: _Fix) -> tuple[float, float, float]:
        """(δᵀ Σ⁻¹ δ, translation jump m, rotation jump deg) of ``fix`` against ``anchor``
        carried by the odometry."""
        T_motion = anchor.T_odom_cam.inverse() @ fix.T_odom_cam   # camera then -> camera now
        T_pred = anchor.T_map_cam @ T_motion
        delta = (fix.T_map_cam @ T_pred.inverse()).log()          # left perturbation, map frame
        Ad = T_pred.adjoint()                                     # the motion's right noise, moved left
        S = fix.covariance + anchor.covariance + Ad @ self.odometry.covariance(T_motion) @ Ad.T
        nees = float(delta @ np.linalg.solve(S, delta))
        jump_m, jump_deg = fix.T_map_cam.distance(T_pred)
        return nees, jump_m, jump_deg
