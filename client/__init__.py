"""CloudVision robot SDK: localize camera images in maps served by a CloudVision server.

    from cloudvision_vps.client import Client, Camera

    camera = Camera.from_ros_camera_info(camera_info_msg)   # or Camera("PINHOLE", w, h, [...])
    with Client("http://server:8000", api_key="...") as cv:
        result = cv.localize(map_id, rgb_array, camera)      # (H, W, 3) uint8, path or bytes
        if result.localized:
            publish(result.to_ros(frame_id="map"))           # PoseWithCovarianceStamped-shaped

Before a filter trusts a fix, test it against the odometry (``FixGate``, client/trust.py): an
exactly repeating place can give a pose one period off at confidence 1.0.

Light on purpose: numpy, httpx and Pillow (JPEG queries) only (no OpenCV, torch or
server libraries). Queries go as JPEG quality 90 unless ``image_format="png"``. The
exception tree is documented in ``cloudvision_vps.client.errors``.
"""
from cloudvision_vps.geometry import Camera, Pose

from ._core import DEFAULT_TIMEOUT, RetryPolicy
from .clients import AsyncClient, Client
from .errors import (
    APIError,
    AuthenticationError,
    CloudVisionError,
    ConnectError,
    InvalidArgumentError,
    InvalidInputError,
    JobFailedError,
    JobTimeoutError,
    NotFoundError,
    OverloadedError,
    PayloadTooLargeError,
    PermissionDeniedError,
    ServerError,
    TimeoutError,
    TransportError,
)
from .imaging import encode_jpeg, encode_png
from .models import Job, LocalizationResult, MapInfo, Prior
from .trust import FixGate, GateDecision, OdometryNoise

__all__ = [
    "Client", "AsyncClient", "Camera", "Pose", "Prior", "LocalizationResult", "MapInfo", "Job",
    "RetryPolicy", "DEFAULT_TIMEOUT", "encode_png", "encode_jpeg",
    "FixGate", "OdometryNoise", "GateDecision",
    "CloudVisionError", "InvalidArgumentError", "TransportError", "ConnectError", "TimeoutError", "APIError",
    "AuthenticationError", "PermissionDeniedError", "NotFoundError", "PayloadTooLargeError",
    "InvalidInputError", "OverloadedError", "ServerError", "JobFailedError", "JobTimeoutError",
]
