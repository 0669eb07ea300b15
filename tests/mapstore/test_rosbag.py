"""ROS1 and ROS2 bags written here with rosbags itself, then read back as recordings."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Pose, interpolate_poses, so3_exp
from cloudvision_vps.mapstore.readers import RecordingError, read_recording

from synth import CAM, T_CAM_LIDAR, Room, trajectory

# base_link -> velodyne (static), odom -> base_link (odometry / dynamic tf)
T_BASE_LIDAR = Pose(so3_exp(np.array([0, 0, 0.1])), [0.3, 0.0, 0.5])


def _msgs(ts, version: int):
    """Message builders for the typestore in use."""
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]

    def header(t, frame):
        kw = dict(stamp=Time(sec=int(t), nanosec=int(round((t % 1) * 1e9))), frame_id=frame)
        if version == 1:
            kw["seq"] = 0
        return Header(**kw)

    def vec(p):
        return T["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def quat(P):
        q = P.quat_xyzw()
        return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def tf(t, parent, child, P):
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=vec(P.t), rotation=quat(P)))

    def cloud(t, pts):
        F = T["sensor_msgs/msg/PointField"]
        fields = [F(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("xyz")]
        fields.append(F(name="intensity", offset=12, datatype=7, count=1))
        data = np.hstack([pts, np.full((len(pts), 1), 0.5, np.float32)]).astype("<f4").view(np.uint8).ravel()
        return T["sensor_msgs/msg/PointCloud2"](
            header=header(t, "velodyne"), height=1, width=len(pts), fields=fields, is_bigendian=False,
            point_step=16, row_step=16 * len(pts), data=data, is_dense=True)

    def image(t, rgb):
        h, w = rgb.shape[:2]
        return T["sensor_msgs/msg/Image"](header=header(t, "camera_optical"), height=h, width=w,
                                          encoding="rgb8", is_bigendian=0, step=3 * w,
                                          data=rgb.reshape(-1).copy())

    def info(t):
        d = CAM.to_ros_camera_info()
        up = (lambda k: k.upper()) if version == 1 else (lambda k: k.lower())
        kw = {up("d"): np.array(d["D"], float), up("k"): np.array(d["K"], float),
              up("r"): np.array(d["R"], float), up("p"): np.array(d["P"], float)}
        RoI = T["sensor_msgs/msg/RegionOfInterest"]
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(t, "camera_optical"), height=CAM.height, width=CAM.width,
            distortion_model="plumb_bob", binning_x=0, binning_y=0,
            roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False), **kw)

    def odom(t, P):
        G = T
        pose = G["geometry_msgs/msg/PoseWithCovariance"](
            pose=G["geometry_msgs/msg/Pose"](position=G["geometry_msgs/msg/Point"](
                x=P.t[0], y=P.t[1], z=P.t[2]), orientation=quat(P)), covariance=np.zeros(36))
        tw = G["geometry_msgs/msg/TwistWithCovariance"](
            twist=G["geometry_msgs/msg/Twist"](linear=vec([0, 0, 0]), angular=vec([0, 0, 0])),
            covariance=np.zeros(36))
        return G["nav_msgs/msg/Odometry"](header=header(t, "odom"), child_frame_id="base_link",
                                           pose=pose, twist=tw)

    return tf, cloud, image, info, odom


def write_bag(path, version: int, room: Room, n: int = 4):
    """-> true T_world_cam at each image stamp (images 10 ms after the scans)."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    if version == 1:  # noetic's store lacks tf2_msgs: register it as ROS 1 defines it
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                       "tf2_msgs/msg/TFMessage"))
    tf, cloud, image, info, odom = _msgs(ts, version)
    if version == 1:
        from rosbags.rosbag1 import Writer

        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        writer, ser = Writer(path, version=9), ts.serialize_cdr
    TF = "tf2_msgs/msg/TFMessage"
    T_wc = trajectory(n)
    T_base_cam = T_BASE_LIDAR @ T_CAM_LIDAR.inverse()
    with writer:
        c = {
            "cloud": writer.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=ts),
            "image": writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts),
            "info": writer.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts),
            "odom": writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts),
            "tfs": writer.add_connection("/tf_static", TF, typestore=ts),
        }
        static = ts.types[TF](transforms=[tf(0.0, "base_link", "velodyne", T_BASE_LIDAR),
                                          tf(0.0, "base_link", "camera_optical", T_base_cam)])
        writer.write(c["tfs"], 1, ser(static, TF))
        rng = np.random.default_rng(0)
        for i, T in enumerate(T_wc):
            t = 10.0 + 0.1 * i
            T_world_lidar = T @ T_CAM_LIDAR
            ns = int(t * 1e9)
            writer.write(c["odom"], ns, ser(odom(t, T_world_lidar @ T_BASE_LIDAR.inverse()), "nav_msgs/msg/Odometry"))
            writer.write(c["cloud"], ns, ser(cloud(t, room.scan(T_world_lidar)), "sensor_msgs/msg/PointCloud2"))
            writer.write(c["info"], ns, ser(info(t), "sensor_msgs/msg/CameraInfo"))
            # the image at the same pose (a static rig between samples), 10 ms later in time
            rgb = rng.integers(0, 255, (CAM.height, CAM.width, 3), np.uint8)
            writer.write(c["image"], ns + 10_000_000, ser(image(t + 0.01, rgb), "sensor_msgs/msg/Image"))
    return T_wc


@pytest.fixture(scope="module")
def room():
    return Room()


@pytest.mark.parametrize("version", [1, 2])
def test_bag_odometry_and_tf_static(tmp_path, room, version):
    path = tmp_path / ("rec.bag" if version == 1 else "rec")
    T_true = write_bag(path, version, room)
    rec = read_recording(path, "rosbag")
    # the last image (10 ms after the last odometry message) has no pose: dropped
    assert rec.metadata["pose_source"] == "odom" and len(rec) == 3 and rec.kind == "lidar"
    assert rec.frames[0].camera == CAM
    times = 10.0 + 0.1 * np.arange(len(T_true))
    for f, T in zip(rec.frames, T_true):
        # camera pose interpolated at the image stamp: 10 % of the way to the next sample
        expect = interpolate_poses(times, T_true, [f.timestamp])[0]
        dt, dr = f.T_world_cam.distance(expect)
        # (the reader interpolates the odometry frame, the truth the camera: the lever arm
        # makes their straight-line translations differ by ~1e-5 m over 10 ms)
        assert dt < 1e-4 and dr < 1e-4
        assert f.T_world_cam.distance(T)[0] > 0.01
        e = f.lidar.T_cam_lidar.distance(T_CAM_LIDAR)
        assert e[0] < 1e-6 and e[1] < 1e-4
        pts, inten = f.lidar.load()
        assert np.percentile(room.distance(f.lidar.T_world_lidar.transform(pts)), 99) < 1e-3
        assert np.allclose(inten, 0.5)
        png = f.load_image()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_bag_flags_and_errors(tmp_path, room):
    path = tmp_path / "rec"
    write_bag(path, 2, room, n=3)
    wrong = Pose(np.eye(3), [1, 2, 3])
    rec = read_recording(path, "rosbag", T_cam_lidar=wrong)
    assert rec.frames[0].lidar.T_cam_lidar.distance(wrong)[0] < 1e-9
    rec = read_recording(path, "rosbag", pose_source="none")
    assert not rec.has_poses
    with pytest.raises(RecordingError, match="topic '/nope' not in the bag"):
        read_recording(path, "rosbag", cloud_topic="/nope")
    with pytest.raises(RecordingError, match="bag not found"):
        read_recording(tmp_path / "missing.bag", "rosbag")
    with pytest.raises(RecordingError, match="no scan has an image within 0.001 s"):
        read_recording(path, "rosbag", max_dt=0.001)
