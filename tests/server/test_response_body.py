"""The JSON answer of a localization (services.localize.response_body): the ambiguous
verdict's other place travels only with a localized pose."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.api.schemas import LocalizeResponse
from cloudvision_vps.server.services.localize import response_body


@dataclass
class _Result:
    status: str
    T_map_cam: Pose | None
    T_map_cam_alternative: Pose | None
    covariance: np.ndarray | None = None
    confidence: float = 0.4
    references: tuple = ("a.png",)
    num_points: int = 100
    timings_ms: dict | None = None
    message: str = "ambiguous: pnp:b.png is 1.00 m / 0.0 deg away; from pnp:a.png: converged"


def _body(result) -> dict:
    body = response_body(result, map_id="m", request_id="r", timestamp=None, decode_ms=1.0,
                         total_ms=2.0)
    LocalizeResponse.model_validate(body)  # the schema of openapi.yaml
    return body


def test_the_other_place_of_an_ambiguous_localized_pose_is_returned():
    here, there = Pose.identity(), Pose.from_Rt(np.eye(3), [1.0, 0.0, 0.0])
    body = _body(_Result("localized", here, there, np.eye(6) * 1e-4))
    assert body["T_map_cam_alternative"]["translation"] == [1.0, 0.0, 0.0]
    assert body["T_map_cam_alternative"]["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert _body(_Result("localized", here, None, np.eye(6) * 1e-4))["T_map_cam_alternative"] is None
    # not localized: no pose of either place leaves the server
    body = _body(_Result("not_localized", None, there))
    assert body["T_map_cam"] is None and body["T_map_cam_alternative"] is None
