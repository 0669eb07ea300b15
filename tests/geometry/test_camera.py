import cv2
import numpy as np
import pytest

from cloudvision_vps.geometry import PARAM_NAMES, Camera

CAMERAS = {
    "SIMPLE_PINHOLE": [500.0, 319.5, 239.5],
    "PINHOLE": [520.0, 510.0, 320.2, 241.7],
    "SIMPLE_RADIAL": [500.0, 320.0, 240.0, -0.08],
    "RADIAL": [500.0, 320.0, 240.0, -0.1, 0.02],
    "OPENCV": [520.0, 515.0, 318.0, 242.0, -0.12, 0.03, 0.001, -0.0015],
    "FULL_OPENCV": [520.0, 515.0, 318.0, 242.0, -0.12, 0.03, 0.001, -0.0015, 0.002, 0.01, -0.002, 0.001],
    "OPENCV_FISHEYE": [300.0, 302.0, 320.0, 240.0, 0.05, -0.01, 0.003, -0.0005],
}


def make(model):
    return Camera(model, 640, 480, CAMERAS[model])


def points_in_view(n=200, seed=0, spread=0.6):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.5, 10.0, n)
    xy = rng.uniform(-spread, spread, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_project_unproject_round_trip(model):
    cam = make(model)
    p = points_in_view()
    uv, valid = cam.project(p)
    rays = cam.unproject(uv[valid])
    np.testing.assert_allclose(rays * p[valid, 2:3], p[valid], atol=1e-8)


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_jacobian_matches_finite_differences(model):
    cam = make(model)
    p = points_in_view(50, seed=1)
    _, _, J = cam.project_with_jacobian(p)
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        up, _ = cam._project(p + d)
        um, _ = cam._project(p - d)
        np.testing.assert_allclose(J[:, :, k], (up - um) / (2 * eps), rtol=1e-5, atol=1e-4)


def test_jacobian_at_optical_axis_is_finite():
    cam = make("OPENCV_FISHEYE")
    _, _, J = cam.project_with_jacobian(np.array([[0.0, 0.0, 2.0]]))
    assert np.all(np.isfinite(J))
    np.testing.assert_allclose(J[0, :, :2], np.diag([cam.fx, cam.fy]) / 2.0, rtol=1e-9)


@pytest.mark.parametrize("model", ["OPENCV", "FULL_OPENCV", "PINHOLE", "RADIAL"])
def test_agrees_with_cv2_project_points(model):
    cam = make(model)
    p = points_in_view(300, seed=2)
    fx, fy, cx, cy = cam.fx, cam.fy, *cam.c
    prm = cam.params
    if model == "PINHOLE":
        dist = np.zeros(5)
    elif model == "RADIAL":
        dist = np.array([prm[3], prm[4], 0, 0, 0])
    else:  # COLMAP's OPENCV / FULL_OPENCV order is OpenCV's: k1, k2, p1, p2[, k3, k4, k5, k6]
        dist = np.array(prm[4:])
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dist)
    uv, _ = cam.project(p)
    np.testing.assert_allclose(uv, ref[:, 0], atol=1e-6)


def test_agrees_with_cv2_fisheye_project_points():
    cam = make("OPENCV_FISHEYE")
    p = points_in_view(300, seed=3, spread=1.5)
    K = cam.K
    ref, _ = cv2.fisheye.projectPoints(p[None], np.zeros(3), np.zeros(3), K, cam.params[4:8])
    uv, _ = cam.project(p)
    np.testing.assert_allclose(uv, ref[0], atol=1e-6)


def test_behind_camera_and_outside_image_invalid():
    cam = make("PINHOLE")
    uv, valid = cam.project(np.array([[0, 0, -1.0], [0, 0, 1.0], [100.0, 0, 1.0]]))
    assert valid.tolist() == [False, True, False]


def test_scaling_keeps_rays():
    cam = make("OPENCV")
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    p = points_in_view(20, seed=4)
    uv, _ = cam.project(p)
    uv2, _ = half.project(p)
    np.testing.assert_allclose(uv2, 0.5 * (uv + 0.5) - 0.5, atol=1e-9)
    back = half.resized(640, 480)
    np.testing.assert_allclose(back.params, cam.params, atol=1e-9)


@pytest.mark.parametrize("model", ["SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"])
def test_one_focal_models_scale_unequally_to_their_two_focal_equivalent(model):
    cam = make(model)
    p = points_in_view(50, seed=5)
    uv, _ = cam.project(p)
    same = cam.two_focal_equivalent()
    assert same.model in ("PINHOLE", "OPENCV")
    np.testing.assert_allclose(same.project(p)[0], uv, atol=1e-9)
    sx, sy = 31 / 640, 23 / 480  # a feature map's size: not the same factor on both axes
    small = cam.scaled(sx, sy)
    assert (small.width, small.height) == (31, 23) and small.model == same.model
    expected = np.column_stack([sx * (uv[:, 0] + 0.5) - 0.5, sy * (uv[:, 1] + 0.5) - 0.5])
    np.testing.assert_allclose(small.project(p)[0], expected, atol=1e-9)
    assert cam.scaled(0.5).model == model  # equal factors keep the model


def test_undistort_image_to_pinhole():
    cam = make("OPENCV")
    # an image whose pixel values encode their own coordinates
    u, v = np.meshgrid(np.arange(640, dtype=np.float32), np.arange(480, dtype=np.float32))
    img = np.dstack([u, v, np.zeros_like(u)])
    out, pin = cam.undistort_image(img)
    assert pin.model == "PINHOLE" and out.shape == img.shape
    # a pinhole pixel must hold the distorted coordinates of the same ray
    q = np.array([[100.0, 80.0], [320.0, 240.0], [500.0, 400.0]])
    expected, _ = cam.project(pin.unproject(q))
    got = out[q[:, 1].astype(int), q[:, 0].astype(int), :2]
    np.testing.assert_allclose(got, expected, atol=1e-2)


def test_colmap_constructor_and_pixel_center():
    cam = Camera.from_colmap("SIMPLE_RADIAL", 640, 480, [500, 320.5, 240.5, 0.01], pixel_center=0.5)
    np.testing.assert_allclose(cam.c, [320.0, 240.0])
    for model, names in PARAM_NAMES.items():
        assert Camera.from_colmap(model, 10, 10, [1.0] * len(names)).model == model


def test_ros_camera_info():
    info = {"width": 640, "height": 480, "distortion_model": "plumb_bob",
            "D": [-0.1, 0.01, 0.001, 0.002, 0.0], "K": [500, 0, 320, 0, 505, 240, 0, 0, 1]}
    cam = Camera.from_ros_camera_info(info)
    assert cam.model == "OPENCV"
    np.testing.assert_allclose(cam.params, [500, 505, 320, 240, -0.1, 0.01, 0.001, 0.002])
    assert Camera.from_ros_camera_info(cam.to_ros_camera_info()) == cam
    info["D"] = [-0.1, 0.01, 0.001, 0.002, 0.003]
    assert Camera.from_ros_camera_info(info).model == "FULL_OPENCV"
    fish = {"width": 640, "height": 480, "distortion_model": "equidistant",
            "d": [0.1, 0.01, 0.0, 0.0], "k": [300, 0, 320, 0, 300, 240, 0, 0, 1]}
    assert Camera.from_ros_camera_info(fish).model == "OPENCV_FISHEYE"
    assert Camera.from_ros_camera_info({**info, "D": []}).model == "PINHOLE"
    with pytest.raises(ValueError, match="uncalibrated"):
        Camera.from_ros_camera_info({**info, "K": [0] * 9})
    with pytest.raises(ValueError, match="distortion_model"):
        Camera.from_ros_camera_info({**info, "distortion_model": "weird"})


def test_dict_round_trip():
    cam = make("OPENCV_FISHEYE")
    assert Camera.from_dict(cam.to_dict()) == cam
    with pytest.raises(ValueError, match="missing"):
        Camera.from_dict({"model": "PINHOLE"})


@pytest.mark.parametrize(
    "model, params, width, msg",
    [
        ("PINHOLE", [-500, 500, 320, 240], 640, "focal"),
        ("PINHOLE", [0, 500, 320, 240], 640, "focal"),
        ("SIMPLE_PINHOLE", [np.nan, 320, 240], 640, "finite"),
        ("PINHOLE", [500, 500, 320], 640, "takes 4 params"),
        ("OPENCV", [500, 500, 320, 240], 640, "takes 8 params"),
        ("PINHOLE", [500, 500, 320, 240], 0, "width"),
        ("PINHOLE", ["a", 500, 320, 240], 640, "numbers"),
        ("KANNALA", [500], 640, "unknown camera model"),
        ("PINHOLE", [5e-324, 500, 320, 240], 640, "positive normal"),
        ("SIMPLE_PINHOLE", [True, 320, 240], 640, "booleans"),
        ("PINHOLE", [500, 500, 320, 240], True, "width"),
    ],
)
def test_invalid_parameters_raise(model, params, width, msg):
    with pytest.raises(ValueError, match=msg):
        Camera(model, width, 480, params)
