"""One localize query: build it from the request's values, check and decode the image, run
the engine, and shape the answer (docs/api.md "Localize"). Blocking parts run in a worker
thread. The request's JSON and wire schema are the API layer's (api/routes/localize.py):
this module imports nothing of it."""
from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cloudvision_vps.client.models import pose_to_wire
from cloudvision_vps.geometry import Camera, Pose

from .engine import Engine, PriorSpec

logger = logging.getLogger(__name__)


class InvalidQuery(ValueError):
    """A user mistake in a localize request; ``code`` is the API error code (422)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


@dataclass
class Query:
    """A localize request in the engine's terms (built by ``make_query``)."""
    camera: Camera
    prior: PriorSpec | None
    options: dict
    timestamp: float | None = None


@dataclass(frozen=True)
class PriorValues:
    """A pose prior as the request states it: ``T_map_cam``'s translation (m) and rotation
    (quaternion x, y, z, w), and its standard deviations."""
    translation: Sequence[float]
    rotation_xyzw: Sequence[float]
    sigma_translation_m: float
    sigma_rotation_deg: float


# a camera is refused unless its intrinsics describe a possible camera of its image size:
# focal lengths 0.01..1000 x the longer side (fields of view ~178 deg to 0.06 deg), fx/fy
# within 1:10, principal point within one image size of the image, distortion |k| <= 1000
_FOCAL_RANGE = (1e-2, 1e3)
_MAX_FOCAL_RATIO = 10.0
_MAX_DISTORTION = 1e3


def make_query(model: str, width: int, height: int, params: Sequence[float], *,
               prior: PriorValues | None = None, options: dict | None = None,
               timestamp: float | None = None) -> Query:
    """A request's values (already checked against the wire schema by the API layer) ->
    Query; raises InvalidQuery. The camera's values are checked against its image by
    ``check_camera`` (after ``check_image_header``, so that an image bomb is named as such
    whatever camera comes with it)."""
    try:
        camera = Camera(model, width, height, params)
    except ValueError as exc:
        raise InvalidQuery("invalid_camera", f"request.camera: {exc}") from None
    prior_spec = None
    if prior is not None:
        qv = np.asarray(prior.rotation_xyzw, dtype=np.float64)
        if not 0.5 < np.linalg.norm(qv) < 1.5:
            raise InvalidQuery("invalid_input", "request.prior.rotation: not a unit quaternion")
        t = np.asarray(prior.translation)
        if not np.all(np.abs(t) < 1e9) or not (1e-9 < prior.sigma_translation_m < 1e9) \
                or not (1e-9 < prior.sigma_rotation_deg <= 360):
            raise InvalidQuery("invalid_input", "request.prior: translation within 1e9 m, "
                               "sigma_translation_m in (1e-9, 1e9), sigma_rotation_deg in "
                               "(1e-9, 360] please")
        prior_spec = PriorSpec(Pose.from_quat_xyzw(qv, t), prior.sigma_translation_m,
                               prior.sigma_rotation_deg)
    return Query(camera, prior_spec, dict(options or {}), timestamp)


def check_camera(camera: Camera) -> None:
    """Refuse intrinsics no camera of this image size can have (InvalidQuery)."""
    w, h = camera.width, camera.height
    side = max(w, h)
    fx, fy = camera.fx, camera.fy
    lo, hi = _FOCAL_RANGE
    if not (lo * side <= fx <= hi * side and lo * side <= fy <= hi * side):
        raise InvalidQuery("invalid_camera", f"request.camera: focal length {fx:.6g}, {fy:.6g} "
                           f"px is implausible for a {w}x{h} image (allowed: {lo:g} to {hi:g} "
                           f"times the longer side)")
    if max(fx, fy) > _MAX_FOCAL_RATIO * min(fx, fy):
        raise InvalidQuery("invalid_camera", f"request.camera: fx/fy = {fx / fy:.4g} is beyond "
                           f"1:{_MAX_FOCAL_RATIO:g}")
    cx, cy = camera.c
    if not (-w <= cx <= 2 * w and -h <= cy <= 2 * h):
        raise InvalidQuery("invalid_camera", f"request.camera: principal point ({cx:.6g}, "
                           f"{cy:.6g}) is more than one image size outside the {w}x{h} image")
    n_core = 3 if camera.model.startswith(("SIMPLE_", "RADIAL")) else 4
    dist = camera.params[n_core:]
    if dist.size and np.max(np.abs(dist)) > _MAX_DISTORTION:
        raise InvalidQuery("invalid_camera", f"request.camera: distortion coefficients must be "
                           f"within +-{_MAX_DISTORTION:g}")


def check_image_header(data: bytes, camera: Camera, max_pixels: int, min_side: int = 16,
                       max_aspect: float = 20.0) -> tuple[int, int]:
    """Refuse an image before decoding it: unknown kind, damaged header, more pixels than
    ``max_pixels`` (decompression bombs), a size different from the camera's, a side under
    ``min_side`` or an aspect ratio beyond ``max_aspect`` (the engine's coarsest feature map
    needs a few pixels on each side). -> (width, height)."""
    from cloudvision_vps.mapstore.format.imagefile import image_size

    try:
        w, h = image_size(data)
    except ValueError as exc:
        raise InvalidQuery("invalid_image", f"image: {exc}") from None
    if w <= 0 or h <= 0:
        raise InvalidQuery("invalid_image", f"image: header declares {w}x{h} pixels")
    if w * h > max_pixels:
        raise InvalidQuery("invalid_image",
                           f"image: {w}x{h} is more than the limit of {max_pixels} pixels")
    if (w, h) != (camera.width, camera.height):
        raise InvalidQuery("invalid_image", f"image: is {w}x{h}, camera says "
                                            f"{camera.width}x{camera.height}")
    if min(w, h) < min_side:
        raise InvalidQuery("invalid_image", f"image: {w}x{h} is too small (at least {min_side} "
                                            "pixels on each side)")
    if max(w, h) > max_aspect * min(w, h):
        raise InvalidQuery("invalid_image", f"image: {w}x{h} is too elongated (aspect ratio at "
                                            f"most {max_aspect:g}:1)")
    return w, h


def decode_image(data: bytes, camera: Camera) -> np.ndarray:
    """Encoded PNG/JPEG -> (H, W, 3) uint8 RGB; raises InvalidQuery when it does not decode
    to the camera's size."""
    from cloudvision_vps.geometry.imagefile import decode_image as decode

    try:
        return decode(data, "image", size=camera.size)
    except ValueError as exc:
        raise InvalidQuery("invalid_image", f"{exc} (the camera's size)") from None


def run_query(engine: Engine, prepared_getter, map_id: str, image: bytes, query: Query) -> Any:
    """Decode + get the prepared map + localize (blocking). -> (result, decode_ms)."""
    t0 = time.perf_counter()
    rgb = decode_image(image, query.camera)
    decode_ms = 1e3 * (time.perf_counter() - t0)
    prepared = prepared_getter(map_id)
    result = engine.localize(prepared, rgb, query.camera, prior=query.prior,
                             options=query.options or None)
    return result, decode_ms, 1e3 * (time.perf_counter() - t0)


def response_body(result: Any, *, map_id: str, request_id: str, timestamp: float | None,
                  decode_ms: float, total_ms: float) -> dict:
    """LocalizationResult -> the JSON answer of docs/api.md."""
    status = str(result.status)
    pose = result.T_map_cam if status == "localized" else None
    T = None if pose is None else pose_to_wire(pose)
    alt = getattr(result, "T_map_cam_alternative", None) if T else None
    alternative = None if alt is None else pose_to_wire(alt)
    cov = getattr(result, "covariance", None)
    covariance = None
    if pose is not None and cov is not None:
        c = np.asarray(cov, dtype=np.float64)
        if c.shape == (6, 6) and np.all(np.isfinite(c)):
            covariance = [float(x) for x in c.reshape(-1)]
    timings = {}
    for k, v in dict(getattr(result, "timings_ms", {}) or {}).items():
        try:
            timings[str(k)] = float(v)
        except (TypeError, ValueError):
            continue
    timings["decode"] = float(decode_ms)
    timings["total"] = float(total_ms)
    if T is None:
        status = "not_localized"
    confidence = float(getattr(result, "confidence", 0.0) or 0.0)
    return {
        "status": status if status in ("localized", "not_localized") else "not_localized",
        "request_id": request_id, "map_id": map_id, "timestamp": timestamp,
        "T_map_cam": T, "covariance": covariance,
        "confidence": min(max(confidence, 0.0), 1.0) if np.isfinite(confidence) else 0.0,
        "references": [str(r) for r in (getattr(result, "references", None) or [])],
        "num_points": int(getattr(result, "num_points", 0) or 0),
        "timings_ms": timings, "message": str(getattr(result, "message", "") or ""),
        "T_map_cam_alternative": alternative,
    }
