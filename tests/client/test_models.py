"""Typed results: parsing the wire form, ROS conversion (covariance frames), PNG encoding."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.client import LocalizationResult, Pose, Prior, encode_png
from cloudvision_vps.client.models import Job, MapInfo, pose_from_wire, pose_to_wire
from cloudvision_vps.geometry import so3_log


def _result(T: Pose, cov: np.ndarray, ts=1700000000.25) -> LocalizationResult:
    return LocalizationResult.from_dict({
        "status": "localized", "request_id": "r", "map_id": "m", "timestamp": ts,
        **{"T_map_cam": pose_to_wire(T)}, "covariance": cov.reshape(-1).tolist(),
        "confidence": 0.7, "references": ["a.png"], "num_points": 10,
        "timings_ms": {"total": 3}, "message": ""})


def test_pose_wire_round_trip_and_errors():
    T = Pose.exp(np.array([1.0, -2.0, 0.5, 0.3, -0.2, 1.0]))
    back = pose_from_wire(pose_to_wire(T))
    np.testing.assert_allclose(back.matrix(), T.matrix(), atol=1e-12)
    with pytest.raises(ValueError, match="T_map_cam: malformed"):
        pose_from_wire({"translation": [1, 2]}, "T_map_cam")


def test_to_ros_shape_stamp_and_pose():
    T = Pose.exp(np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]))
    r = _result(T, np.eye(6) * 1e-4)
    assert r.localized and r.confidence == 0.7
    np.testing.assert_allclose(r.matrix, T.matrix())
    msg = r.to_ros(frame_id="world")
    assert msg["header"] == {"stamp": {"sec": 1700000000, "nanosec": 250000000}, "frame_id": "world"}
    p, o = msg["pose"]["pose"]["position"], msg["pose"]["pose"]["orientation"]
    np.testing.assert_allclose([p["x"], p["y"], p["z"]], T.t)
    np.testing.assert_allclose([o["x"], o["y"], o["z"], o["w"]], T.quat_xyzw())
    assert len(msg["pose"]["covariance"]) == 36


def test_to_ros_covariance_matches_sampled_errors():
    """Sample T_true = exp(δ) T with δ ~ N(0, Σ); ROS's covariance must describe the spread
    of (position difference, fixed-axis rotation difference)."""
    rng = np.random.default_rng(0)
    T = Pose.from_quat_xyzw([0.1, -0.3, 0.2, 0.9], [8.0, -5.0, 1.5])  # far from the origin
    A = rng.normal(size=(6, 6)) * np.array([0.02] * 3 + [0.01] * 3)
    cov = A @ A.T + np.diag([1e-4] * 3 + [1e-5] * 3)
    deltas = rng.multivariate_normal(np.zeros(6), cov, size=20000)
    errs = []
    for d in deltas:
        Tt = Pose.exp(d) @ T
        errs.append(np.concatenate([Tt.t - T.t, so3_log(Tt.R @ T.R.T)]))
    empirical = np.cov(np.array(errs).T)
    ros = np.array(_result(T, cov).to_ros()["pose"]["covariance"]).reshape(6, 6)
    scale = np.sqrt(np.outer(np.diag(empirical), np.diag(empirical)))
    assert np.abs(ros - empirical).max() / scale.max() < 0.05
    # the naive copy of the left-perturbation covariance is measurably wrong here
    assert np.abs(cov - empirical)[:3, :3].max() / scale.max() > 0.2


def test_not_localized_and_malformed():
    r = LocalizationResult.from_dict({"status": "not_localized", "T_map_cam": None,
                                      "covariance": None, "request_id": "r", "map_id": "m"})
    assert not r.localized and r.matrix is None and r.timestamp is None
    with pytest.raises(ValueError, match="malformed localization result"):
        LocalizationResult.from_dict({"status": "localized", "T_map_cam": {"translation": 1}})
    with pytest.raises(ValueError, match="malformed job"):
        Job.from_dict({"job_id": "j"})
    with pytest.raises(ValueError, match="malformed map"):
        MapInfo.from_dict({"name": "x"})


def test_prior_validation_and_wire():
    T = Pose.from_quat_xyzw([0, 0, 0, 1], [1, 2, 3])
    d = Prior(T, 0.5, 10.0).to_dict()
    assert d == {"translation": [1.0, 2.0, 3.0], "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                 "sigma_translation_m": 0.5, "sigma_rotation_deg": 10.0}
    with pytest.raises(ValueError, match="sigma_t_m"):
        Prior(T, -1.0, 10.0)
    with pytest.raises(TypeError, match="Pose"):
        Prior(np.eye(4), 1.0, 1.0)


@pytest.mark.parametrize("shape", [(5, 7, 3), (1, 1, 3), (33, 2)])
def test_encode_png_decodes_back(shape):
    cv2 = pytest.importorskip("cv2")
    a = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    png = encode_png(a)
    dec = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    if a.ndim == 3:
        dec = dec[..., ::-1]  # OpenCV decodes to BGR
    np.testing.assert_array_equal(dec, a)


def test_encode_png_rejects_bad_arrays():
    with pytest.raises(ValueError, match="uint8"):
        encode_png(np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="shape"):
        encode_png(np.zeros((2, 2, 4), np.uint8))
    with pytest.raises(ValueError, match="empty"):
        encode_png(np.zeros((0, 2, 3), np.uint8))


def _decode(data: bytes) -> np.ndarray:
    from cloudvision_vps.geometry.imagefile import decode_image

    return decode_image(data)


def test_encode_image_jpeg_by_default_png_on_request(tmp_path):
    from cloudvision_vps.client.imaging import encode_image
    from cloudvision_vps.geometry.imagefile import image_size

    y, x = np.mgrid[0:48, 0:64]
    rgb = np.stack([x * 4, y * 5, (x + y) * 2], axis=-1).astype(np.uint8)  # smooth: JPEG-friendly
    name, data, ctype = encode_image(rgb)
    assert (name, ctype, data[:3]) == ("image.jpg", "image/jpeg", b"\xff\xd8\xff")
    assert image_size(data) == (64, 48)
    assert np.abs(_decode(data).astype(int) - rgb).mean() < 3  # q90: close, not exact
    assert len(encode_image(rgb, quality=30)[1]) < len(data)
    name, png, ctype = encode_image(rgb, "png")
    assert (name, ctype) == ("image.png", "image/png") and np.array_equal(_decode(png), rgb)
    # a PNG file is transcoded to JPEG by default, sent as is with "png"
    f = tmp_path / "frame.png"
    f.write_bytes(png)
    name, data, ctype = encode_image(f)
    assert (name, ctype) == ("frame.jpg", "image/jpeg") and image_size(data) == (64, 48)
    assert encode_image(f, "png") == ("frame.png", png, "image/png")
    # a JPEG file is never re-encoded
    jpg = encode_image(rgb)[1]
    assert encode_image(jpg) == ("image.jpg", jpg, "image/jpeg")
    assert encode_image(jpg, quality=10)[1] == jpg


def test_encode_image_rejects_bad_options():
    from cloudvision_vps.client.imaging import encode_image

    rgb = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="image_format"):
        encode_image(rgb, "webp")
    for q in (0, 101, 90.5, True):
        with pytest.raises(ValueError, match="quality"):
            encode_image(rgb, quality=q)
    with pytest.raises(ValueError, match="not a PNG or JPEG"):
        encode_image(b"GIF89a....")


def test_decode_image_checks_size_and_data():
    from cloudvision_vps.geometry.imagefile import decode_image

    png = encode_png(np.zeros((3, 4, 3), np.uint8))
    assert decode_image(png, size=(4, 3)).shape == (3, 4, 3)
    with pytest.raises(ValueError, match="q.png: decodes to 4x3, expected 5x3"):
        decode_image(png, "q.png", size=(5, 3))
    with pytest.raises(ValueError, match="no image data"):
        decode_image(b"")
    with pytest.raises(ValueError, match="could not be decoded"):
        decode_image(png[:30] + b"\0" * 20)


def test_to_ros_of_the_base_frame_and_its_covariance():
    """T_base_cam gives the base's pose; sampled T_true_cam = exp(δ) T_map_cam moves the base
    by the same δ, so the base's ROS covariance describes the base's spread."""
    rng = np.random.default_rng(2)
    T_map_cam = Pose.from_quat_xyzw([0.1, -0.3, 0.2, 0.9], [8.0, -5.0, 1.5])
    # a camera 0.3 m ahead and 1.2 m up on the base, optical frame (z forward = base x)
    T_base_cam = Pose.from_matrix(np.array([[0, 0, 1, 0.3], [-1, 0, 0, 0], [0, -1, 0, 1.2],
                                            [0, 0, 0, 1]], float))
    A = rng.normal(size=(6, 6)) * np.array([0.02] * 3 + [0.01] * 3)
    cov = A @ A.T + np.diag([1e-4] * 3 + [1e-5] * 3)
    r = _result(T_map_cam, cov)
    msg = r.to_ros(T_base_cam=T_base_cam)
    T_map_base = T_map_cam @ T_base_cam.inverse()
    p, o = msg["pose"]["pose"]["position"], msg["pose"]["pose"]["orientation"]
    np.testing.assert_allclose([p["x"], p["y"], p["z"]], T_map_base.t)
    np.testing.assert_allclose([o["x"], o["y"], o["z"], o["w"]], T_map_base.quat_xyzw())
    errs = []
    for d in rng.multivariate_normal(np.zeros(6), cov, size=20000):
        Tb = (Pose.exp(d) @ T_map_cam) @ T_base_cam.inverse()
        errs.append(np.concatenate([Tb.t - T_map_base.t, so3_log(Tb.R @ T_map_base.R.T)]))
    empirical = np.cov(np.array(errs).T)
    ros = np.array(msg["pose"]["covariance"]).reshape(6, 6)
    scale = np.sqrt(np.outer(np.diag(empirical), np.diag(empirical)))
    assert np.abs(ros - empirical).max() / scale.max() < 0.05
    with pytest.raises(TypeError, match="Pose"):
        r.to_ros(T_base_cam=np.eye(4))


def test_result_to_dict_round_trips():
    T = Pose.exp(np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]))
    r = _result(T, np.eye(6) * 1e-4)
    back = LocalizationResult.from_dict(r.to_dict())
    np.testing.assert_allclose(back.matrix, r.matrix)
    np.testing.assert_allclose(back.covariance, r.covariance)
    assert (back.status, back.confidence, back.references, back.timestamp) == \
        (r.status, r.confidence, r.references, r.timestamp)
    import json

    json.dumps(r.to_dict())  # JSON-able
    assert back.T_map_cam_alternative is None and r.to_dict()["T_map_cam_alternative"] is None
    alt = LocalizationResult.from_dict({**r.to_dict(), "T_map_cam_alternative": r.to_dict()["T_map_cam"]})
    np.testing.assert_allclose(alt.T_map_cam_alternative.matrix(), r.matrix)
    assert LocalizationResult.from_dict(alt.to_dict()).T_map_cam_alternative is not None
