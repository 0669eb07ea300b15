"""Camera.from_ros_camera_info on a rectified topic: P, not K + D."""
import numpy as np
import pytest

from cloudvision_vps.geometry import Camera

# a real-looking plumb_bob calibration after image_proc: P differs from K (new camera matrix)
INFO = {
    "width": 640, "height": 480, "distortion_model": "plumb_bob",
    "D": [0.26, -0.95, -0.005, 0.003, 1.16],
    "K": [517.3, 0.0, 318.6, 0.0, 516.5, 255.3, 0.0, 0.0, 1.0],
    "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
    "P": [530.1, 0.0, 320.2, -31.8, 0.0, 529.4, 250.7, 0.0, 0.0, 0.0, 1.0, 0.0],
}


def test_raw_uses_k_and_d_rectified_uses_p():
    raw = Camera.from_ros_camera_info(INFO)
    assert raw.model == "FULL_OPENCV" and raw.params[0] == 517.3
    rect = Camera.from_ros_camera_info(INFO, rectified=True)
    assert rect == Camera("PINHOLE", 640, 480, [530.1, 529.4, 320.2, 250.7])  # Tx ignored
    # ROS 2 lower-case field names and message-like objects work the same way
    class Msg:
        width, height, distortion_model = 640, 480, "plumb_bob"
        k, d, p = INFO["K"], INFO["D"], INFO["P"]
    assert Camera.from_ros_camera_info(Msg(), rectified=True) == rect


@pytest.mark.parametrize("P, msg", [([0.0] * 12, "uncalibrated"), ([1.0] * 9, "12 entries"),
                                    ([500, 1.0, 320, 0, 0, 500, 240, 0, 0, 0, 1, 0], "skew")])
def test_rectified_refuses_a_bad_p(P, msg):
    with pytest.raises(ValueError, match=msg):
        Camera.from_ros_camera_info({**INFO, "P": P}, rectified=True)


def test_round_trip_of_a_pinhole_through_p():
    cam = Camera("PINHOLE", 64, 48, [50.0, 51.0, 31.5, 23.5])
    assert Camera.from_ros_camera_info(cam.to_ros_camera_info(), rectified=True) == cam
    np.testing.assert_allclose(cam.params, [50, 51, 31.5, 23.5])
