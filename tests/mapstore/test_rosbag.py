"""ROS1 and ROS2 bags written here with rosbags itself, then read back as recordings."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose, interpolate_poses, so3_exp
from cloudvision_vps.mapstore.readers import RecordingError, read_recording

from synth import CAM, T_CAM_LIDAR, Room, trajectory

# base_link -> velodyne (static), odom -> base_link (odometry / dynamic tf)
T_BASE_LIDAR = Pose(so3_exp(np.array([0, 0, 0.1])), [0.3, 0.0, 0.5])
TF = "tf2_msgs/msg/TFMessage"
PC2 = "sensor_msgs/msg/PointCloud2"


class Bag:
    """A bag written with rosbags: ``kind`` 'ros1', 'sqlite' (ROS2) or 'mcap' (ROS2)."""

    def __init__(self, path, kind: str):
        from rosbags.typesys import Stores, get_typestore

        self.v = 1 if kind == "ros1" else 2
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.v == 1 else Stores.ROS2_HUMBLE)
        if self.v == 1:  # noetic's store lacks tf2_msgs: register it as ROS 1 defines it
            from rosbags.typesys import get_types_from_msg

            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
            from rosbags.rosbag1 import Writer

            self.writer, self.ser = Writer(path), self.ts.serialize_ros1
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.writer, self.ser = Writer(path, version=9, storage_plugin=plugin), self.ts.serialize_cdr
        self.T = self.ts.types
        self.conns = {}

    def __enter__(self):
        self.writer.open()
        return self

    def __exit__(self, *exc):
        self.writer.close()

    def write(self, topic: str, msgtype: str, t: float, msg) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        self.writer.write(self.conns[topic], int(round(t * 1e9)), self.ser(msg, msgtype))

    # ---- message builders
    def header(self, t, frame):
        kw = dict(stamp=self.T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9))),
                  frame_id=frame)
        if self.v == 1:
            kw["seq"] = 0
        return self.T["std_msgs/msg/Header"](**kw)

    def vec(self, p):
        return self.T["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def quat(self, P):
        q = P.quat_xyzw()
        return self.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def tf(self, t, pairs):
        """pairs: [(parent, child, T_parent_child)] -> TFMessage."""
        T = self.T
        return T[TF](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, p), child_frame_id=c,
            transform=T["geometry_msgs/msg/Transform"](translation=self.vec(P.t), rotation=self.quat(P)))
            for p, c, P in pairs])

    def cloud(self, t, pts, frame="velodyne", times=None, tfield="t", tdtype=(6, "<u4")):
        """x y z intensity (f4) [+ per-point time ``tfield`` of PointField type tdtype]."""
        F = self.T["sensor_msgs/msg/PointField"]
        cols = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")]
        fields = [F(name=n, offset=4 * k, datatype=7, count=1) for k, (n, _) in enumerate(cols)]
        if times is not None:
            cols.append((tfield, tdtype[1]))
            fields.append(F(name=tfield, offset=16, datatype=tdtype[0], count=1))
        rec = np.zeros(len(pts), np.dtype({"names": [c[0] for c in cols], "formats": [c[1] for c in cols],
                                           "offsets": [4 * k for k in range(len(cols))], "itemsize": 24}))
        rec["x"], rec["y"], rec["z"], rec["intensity"] = pts[:, 0], pts[:, 1], pts[:, 2], 0.5
        if times is not None:
            rec[tfield] = times
        return self.T[PC2](header=self.header(t, frame), height=1, width=len(pts), fields=fields,
                           is_bigendian=False, point_step=24, row_step=24 * len(pts),
                           data=rec.view(np.uint8).ravel(), is_dense=True)

    def image(self, t, frame, data: np.ndarray, encoding: str, step: int | None = None):
        h, w = data.shape[:2]
        row = data.reshape(h, -1).view(np.uint8)
        step = step or row.shape[1]
        buf = np.zeros((h, step), np.uint8)
        buf[:, : row.shape[1]] = row
        return self.T["sensor_msgs/msg/Image"](header=self.header(t, frame), height=h, width=w,
                                               encoding=encoding, is_bigendian=0, step=step,
                                               data=buf.reshape(-1))

    def cimage(self, t, frame, data: bytes, fmt: str):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t, frame), format=fmt,
                                                         data=np.frombuffer(data, np.uint8).copy())

    def info(self, t, frame, cam: Camera):
        d = cam.to_ros_camera_info()
        up = (lambda k: k.upper()) if self.v == 1 else (lambda k: k.lower())
        kw = {up(k): np.array(d[k], float) for k in ("D", "K", "R", "P")}
        RoI = self.T["sensor_msgs/msg/RegionOfInterest"]
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t, frame), height=cam.height, width=cam.width,
            distortion_model="plumb_bob", binning_x=0, binning_y=0,
            roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False), **kw)

    def odom(self, t, P, child="base_link"):
        G = self.T
        pose = G["geometry_msgs/msg/PoseWithCovariance"](
            pose=G["geometry_msgs/msg/Pose"](position=G["geometry_msgs/msg/Point"](
                x=P.t[0], y=P.t[1], z=P.t[2]), orientation=self.quat(P)), covariance=np.zeros(36))
        tw = G["geometry_msgs/msg/TwistWithCovariance"](
            twist=G["geometry_msgs/msg/Twist"](linear=self.vec([0, 0, 0]), angular=self.vec([0, 0, 0])),
            covariance=np.zeros(36))
        return G["nav_msgs/msg/Odometry"](header=self.header(t, "odom"), child_frame_id=child,
                                          pose=pose, twist=tw)


def write_bag(path, version: int, room: Room, n: int = 4):
    """-> true T_world_cam at each image stamp (images 10 ms after the scans)."""
    T_wc = trajectory(n)
    T_base_cam = T_BASE_LIDAR @ T_CAM_LIDAR.inverse()
    rng = np.random.default_rng(0)
    with Bag(path, "ros1" if version == 1 else "sqlite") as b:
        b.write("/tf_static", TF, 1e-9, b.tf(0.0, [("base_link", "velodyne", T_BASE_LIDAR),
                                                  ("base_link", "camera_optical", T_base_cam)]))
        for i, T in enumerate(T_wc):
            t = 10.0 + 0.1 * i
            T_world_lidar = T @ T_CAM_LIDAR
            b.write("/odom", "nav_msgs/msg/Odometry", t, b.odom(t, T_world_lidar @ T_BASE_LIDAR.inverse()))
            b.write("/velodyne_points", PC2, t, b.cloud(t, room.scan(T_world_lidar)))
            b.write("/camera/camera_info", "sensor_msgs/msg/CameraInfo", t, b.info(t, "camera_optical", CAM))
            # the image at the same pose (a static rig between samples), 10 ms later in time
            rgb = rng.integers(0, 255, (CAM.height, CAM.width, 3), np.uint8)
            b.write("/camera/image_raw", "sensor_msgs/msg/Image", t + 0.01,
                    b.image(t + 0.01, "camera_optical", rgb, "rgb8"))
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
    assert rec.metadata["point_time_field"] is None and rec.metadata["deskew"] is False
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


# ----------------------------------------------------------------------------- tf buffer
def test_tf_lookup_sorts_once_and_interpolates(room):
    """60k samples added out of order: lookups match interpolate_poses, and the samples are
    sorted once, not per lookup (the O(log n) path)."""
    from types import SimpleNamespace as NS

    from cloudvision_vps.mapstore.readers.tf import TfBuffer

    n = 60_000
    times = 100.0 + 0.01 * np.arange(n)
    poses = [Pose(so3_exp(np.array([0.0, 0.0, 0.001 * i])), [0.01 * i, 0.0, 0.0]) for i in range(0, n, 1)]

    def tr(t, P):
        q = P.quat_xyzw()
        return NS(header=NS(frame_id="odom", stamp=NS(sec=int(t), nanosec=int(round((t % 1) * 1e9)))),
                  child_frame_id="base_link",
                  transform=NS(translation=NS(x=P.t[0], y=P.t[1], z=P.t[2]),
                               rotation=NS(x=q[0], y=q[1], z=q[2], w=q[3])))

    buf = TfBuffer()
    order = np.random.default_rng(0).permutation(n)
    buf.add([tr(times[k], poses[k]) for k in order], static=False)
    track = buf.dynamic[("odom", "base_link")]
    q = [100.123, 250.005, 699.985]
    expect = interpolate_poses(times, poses, q)
    first = None
    for t, E in zip(q, expect):
        got = buf.lookup("odom", "base_link", t)
        assert got.distance(E)[0] < 1e-6 and got.distance(E)[1] < 1e-4
        inv = buf.lookup("base_link", "odom", t)
        assert (inv @ got).distance(Pose.identity())[0] < 1e-9
        first = first or track.arrays()
        assert track.arrays() is first  # sorted once, kept
    assert buf.lookup("odom", "base_link", times[-1] + 0.5) is None  # no extrapolation
    assert buf.lookup("odom", "base_link", times[-1] + 5e-4) is not None  # within the slack


# ----------------------------------------------------------------------------- deskew
OMEGA = 2.0                    # rad/s yaw: 0.2 rad during one 0.1 s sweep
VEL = np.array([1.0, 0.3, 0])  # m/s


def _T_world_lidar(t, omega=OMEGA, vel=VEL):
    return Pose(so3_exp(np.array([0, 0, omega * (t - 10.0)])), np.array([-2.0, -0.5, 1.4]) + vel * (t - 10.0))


def _rotating_scan(room, t0, groups=36, per=10, beams=32, motion=_T_world_lidar, seed=None):
    """A 0.1 s sweep started at t0: azimuth group g is fired at t0 + 0.1 g / groups from the
    pose at that time. -> (points in the LiDAR frame at their firing time, firing times)."""
    el = np.radians(np.linspace(-25, 25, beams))
    rng = np.random.default_rng(seed)  # seed: firing azimuths jittered (repeats make ICP stick)
    pts, times = [], []
    for g in range(groups):
        tg = t0 + 0.1 * g / groups
        jitter = rng.uniform(0, 1, per) if seed is not None else 0.0
        az = np.radians(360.0 * (g * per + np.arange(per) + jitter) / (groups * per))
        E, A = np.meshgrid(el, az)
        d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
        T = motion(tg)
        r = room.cast(T.t, d @ T.R.T)
        ok = np.isfinite(r)
        pts.append((d[ok] * r[ok, None]).astype(np.float32))
        times.append(np.full(ok.sum(), tg))
    return np.concatenate(pts), np.concatenate(times)


# (time field, PointField datatype, numpy type, stamp at sweep start/end, value of a point)
STYLES = {
    "ouster_t_ns": ("t", (6, "<u4"), "start", lambda tp, ts: np.round((tp - ts) * 1e9)),
    "velodyne_time_rel_s": ("time", (7, "<f4"), "end", lambda tp, ts: tp - ts),
    "hesai_timestamp_abs_s": ("timestamp", (8, "<f8"), "start", lambda tp, ts: tp),
}


@pytest.mark.parametrize("style,kind", [("ouster_t_ns", "ros1"), ("velodyne_time_rel_s", "sqlite"),
                                        ("hesai_timestamp_abs_s", "mcap")])
def test_deskew_rotating_scan_with_per_point_time(tmp_path, room, style, kind):
    tfield, tdtype, at, value = STYLES[style]
    path = tmp_path / ("rec.bag" if kind == "ros1" else "rec")
    starts = [10.0, 10.1, 10.2]
    with Bag(path, kind) as b:
        b.write("/tf_static", TF, 1e-9, b.tf(0.0, [("velodyne", "camera_optical", T_CAM_LIDAR.inverse())]))
        for t in np.arange(9.9, 10.45, 0.01):  # 100 Hz odometry of the LiDAR itself
            b.write("/odom", "nav_msgs/msg/Odometry", t, b.odom(t, _T_world_lidar(t), child="velodyne"))
        for t0 in starts:
            pts, tp = _rotating_scan(room, t0)
            ts = t0 if at == "start" else t0 + 0.1
            b.write("/lidar/points", PC2, ts, b.cloud(ts, pts, times=value(tp, ts), tfield=tfield, tdtype=tdtype))
            b.write("/camera/camera_info", "sensor_msgs/msg/CameraInfo", ts, b.info(ts, "camera_optical", CAM))
            b.write("/camera/image_raw", "sensor_msgs/msg/Image", ts,
                    b.image(ts, "camera_optical", np.full((CAM.height, CAM.width, 3), 99, np.uint8), "rgb8"))
    rec = read_recording(path, "rosbag")
    assert rec.metadata["point_time_field"] == tfield and rec.metadata["deskew"] is True
    raw = read_recording(path, "rosbag", deskew=False)
    assert raw.metadata["deskew"] is False and len(rec) == len(raw) == 3
    for f, g in zip(rec.frames, raw.frames):
        T = f.lidar.T_world_lidar
        assert T.distance(_T_world_lidar(f.lidar.timestamp))[0] < 1e-6
        fixed = np.percentile(room.distance(T.transform(f.lidar.load()[0])), 99)
        skewed = np.percentile(room.distance(T.transform(g.lidar.load()[0])), 99)
        # odometry interpolates on a straight line, deskew follows the constant twist (an
        # arc): a few mm apart over a 0.1 s sweep; the skew itself is tens of centimetres
        assert fixed < 0.01, fixed
        assert skewed > 0.1, skewed


# ----------------------------------------------------------------------------- encodings, cameras
def _smooth_bgr(h, w):
    """A smooth colour image (demosaicing and chroma subsampling leave it nearly intact)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.stack([40 + 150 * x / w, 60 + 120 * y / h, 200 - 100 * (x + y) / (w + h)], -1).astype(np.uint8)


def _encodings(bgr):
    """encoding -> (Image kwargs or CompressedImage bytes, expected decode, grey?, tolerance)."""
    import cv2

    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    rgb = np.ascontiguousarray(bgr[..., ::-1])
    bayer = np.zeros(gray.shape, np.uint8)  # RGGB: R at (0,0), G at (0,1)/(1,0), B at (1,1)
    bayer[0::2, 0::2], bayer[0::2, 1::2] = rgb[0::2, 0::2, 0], rgb[0::2, 1::2, 1]
    bayer[1::2, 0::2], bayer[1::2, 1::2] = rgb[1::2, 0::2, 1], rgb[1::2, 1::2, 2]
    return {
        "rgb8": (dict(data=rgb, encoding="rgb8"), bgr, False, 0),
        "bgr8": (dict(data=bgr, encoding="bgr8", step=3 * bgr.shape[1] + 16), bgr, False, 0),  # padded rows
        "mono8": (dict(data=gray, encoding="mono8"), gray, True, 0),
        "mono16": (dict(data=gray.astype(np.uint16) * 257, encoding="mono16"), gray, True, 1),
        "bayer_rggb8": (dict(data=bayer, encoding="bayer_rggb8"), bgr, False, 6),
        "yuv422": (dict(data=cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_UYVY), encoding="yuv422"), bgr, False, 6),
        "jpeg": (cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes(), bgr, False, 4),
        "png": (cv2.imencode(".png", bgr)[1].tobytes(), bgr, False, 0),
    }


def _cam_extrinsic(k):
    return Pose(so3_exp(np.array([0.0, 0.0, 0.3 * k])) @ T_CAM_LIDAR.R, [0.05 * k, -0.1, 0.02])


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_image_encodings_one_camera_each(tmp_path, room, kind):
    """Eight cameras, one per encoding, each with its own CameraInfo (own size and focal) and
    tf_static extrinsic, read as one recording: frames per scan and camera."""
    import cv2

    path = tmp_path / ("rec.bag" if kind == "ros1" else "rec")
    encs = _encodings(_smooth_bgr(120, 160))
    topics, cams = {}, {}
    with Bag(path, kind) as b:
        statics = []
        for k, enc in enumerate(encs):
            ns = f"/cam_{enc}"
            topics[enc] = f"{ns}/image_raw" + ("/compressed" if enc in ("jpeg", "png") else "")
            cams[enc] = Camera.pinhole(160, 120, 100.0 + k, 100.0 + k, 79.5, 59.5)
            statics.append(("velodyne", f"{ns[1:]}_optical", _cam_extrinsic(k).inverse()))
        b.write("/tf_static", TF, 1e-9, b.tf(0.0, statics))
        for i, T_wc in enumerate(trajectory(3)):  # odometry past the last image
            t = 10.0 + 0.1 * i
            b.write("/odom", "nav_msgs/msg/Odometry", t, b.odom(t, T_wc @ T_CAM_LIDAR, child="velodyne"))
        for i in range(2):
            t = 10.0 + 0.1 * i
            b.write("/velodyne_points", PC2, t, b.cloud(t, room.scan(trajectory(2)[i] @ T_CAM_LIDAR)))
            for k, (enc, (src, _, _, _)) in enumerate(encs.items()):
                ns, frame = f"/cam_{enc}", f"cam_{enc}_optical"
                b.write(f"{ns}/camera_info", "sensor_msgs/msg/CameraInfo", t, b.info(t, frame, cams[enc]))
                ti = t + 0.002 * k
                if isinstance(src, bytes):
                    b.write(topics[enc], "sensor_msgs/msg/CompressedImage", ti, b.cimage(ti, frame, src, enc))
                else:
                    b.write(topics[enc], "sensor_msgs/msg/Image", ti, b.image(ti, frame, **src))
    with pytest.raises(RecordingError, match="several image topics .* comma-separated"):
        read_recording(path, "rosbag")
    rec = read_recording(path, "rosbag", image_topic=",".join(topics.values()))
    assert len(rec) == 2 * len(encs) and rec.kind == "lidar" and rec.has_poses
    assert len({f.name for f in rec.frames}) == len(rec)
    for f in rec.frames:
        enc = next(e for e in encs if f.name.startswith(f"cam_{e}_"))
        src, expect, grey, tol = encs[enc]
        assert f.camera == cams[enc], enc
        k = list(encs).index(enc)
        assert f.lidar.T_cam_lidar.distance(_cam_extrinsic(k))[0] < 1e-6
        img = cv2.imdecode(np.frombuffer(f.load_image(), np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == expect.shape and img.dtype == np.uint8, enc
        err = np.abs(img.astype(int) - expect.astype(int))
        assert np.mean(err) <= tol, (enc, np.mean(err))
        if enc == "bayer_rggb8":  # the colour channels are not swapped (R/B mix-ups are common)
            assert abs(int(img[:, :, 2].mean()) - int(expect[:, :, 2].mean())) < 8
    # the frames of one scan share its loader; the build accumulates each scan once
    assert all(rec.frames[i].lidar.same_scan(rec.frames[0].lidar) for i in range(len(encs)))
    assert not rec.frames[len(encs)].lidar.same_scan(rec.frames[0].lidar)


def test_unsupported_encoding_is_refused_at_open(tmp_path, room):
    path = tmp_path / "rec"
    with Bag(path, "sqlite") as b:
        b.write("/velodyne_points", PC2, 10.0, b.cloud(10.0, room.scan(trajectory(1)[0] @ T_CAM_LIDAR)))
        b.write("/camera/image_raw", "sensor_msgs/msg/Image", 10.0,
                b.image(10.0, "cam", np.zeros((4, 4, 3), np.uint8), "hsv8"))
    with pytest.raises(RecordingError, match="unsupported image encoding 'hsv8'"):
        read_recording(path, "rosbag", camera=CAM, T_cam_lidar=T_CAM_LIDAR)


# ----------------------------------------------------------------------------- streaming
def test_scans_are_read_from_the_bag_when_loaded(tmp_path, room):
    """The recording keeps stamps, not message bytes: once the modules are imported, opening
    the bag leaves a small fraction of its scan data on the Python heap (one message or
    decompressed chunk per topic); scans load right in any order."""
    import tracemalloc

    path = tmp_path / "rec.bag"
    n = 60
    truth = {}
    with Bag(path, "ros1") as b:
        b.write("/tf_static", TF, 1e-9, b.tf(0.0, [("velodyne", "camera_optical", T_CAM_LIDAR.inverse())]))
        rng = np.random.default_rng(1)
        for i in range(n):
            t = 10.0 + 0.1 * i
            pts = rng.normal(0, 5, (20_000, 3)).astype(np.float32)
            truth[round(t, 6)] = pts
            b.write("/lidar", PC2, t, b.cloud(t, pts))
            b.write("/camera/image_raw", "sensor_msgs/msg/Image", t,
                    b.image(t, "camera_optical", np.zeros((120, 160, 3), np.uint8), "rgb8"))
    scan_bytes = n * 20_000 * 24
    read_recording(path, "rosbag", camera=CAM)  # imports, type stores
    tracemalloc.start()
    rec = read_recording(path, "rosbag", camera=CAM)
    held, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert held < scan_bytes / 5, (held, scan_bytes)
    assert len(rec) == n and not rec.has_poses
    for k in [5, 6, 7, 59, 0, 3, 3, 58]:  # forwards, backwards, repeated
        f = rec.frames[k]
        pts, _ = f.lidar.load()
        assert np.array_equal(pts, truth[round(f.lidar.timestamp, 6)])


SLOW = dict(omega=1.0, vel=np.array([0.8, 0.2, 0.0]))  # 0.1 rad and 8 cm a sweep


def _slow(t):
    return _T_world_lidar(t, **SLOW)


def _spinning_bag(path, room, n, with_time=True):
    """n sweeps of the rotating LiDAR, images at the scan stamps, no odometry (kiss-icp)."""
    with Bag(path, "sqlite") as b:
        b.write("/tf_static", TF, 1e-9, b.tf(0.0, [("velodyne", "camera_optical", T_CAM_LIDAR.inverse())]))
        for k in range(n):
            ts = 10.0 + 0.1 * k
            pts, tp = _rotating_scan(room, ts, groups=72, motion=_slow, seed=k)
            b.write("/lidar/points", PC2, ts, b.cloud(ts, pts, times=np.round((tp - ts) * 1e9) if with_time else None))
            b.write("/camera/camera_info", "sensor_msgs/msg/CameraInfo", ts, b.info(ts, "camera_optical", CAM))
            b.write("/camera/image_raw", "sensor_msgs/msg/Image", ts,
                    b.image(ts, "camera_optical", np.full((CAM.height, CAM.width, 3), 99, np.uint8), "rgb8"))


def test_scans_without_bag_poses_keep_their_point_times(tmp_path, room):
    """pose_source none: scans load as recorded, ``load_timed`` gives the per-point times and
    ``load_deskewed`` deskews with poses from elsewhere (here the true trajectory)."""
    from cloudvision_vps.mapstore.readers.deskew import load_deskewed

    path = tmp_path / "spin"
    _spinning_bag(path, room, 3)
    rec = read_recording(path, "rosbag")
    assert rec.metadata["pose_source"] == "none" and rec.metadata["deskew"] is False
    for f in rec.frames:
        raw, _ = f.lidar.load()
        pts, _, times = f.lidar.load_timed()
        assert np.array_equal(raw, pts) and times.min() >= f.lidar.timestamp - 1e-9
        assert 0.09 < times.max() - times.min() < 0.1
        T = _slow(f.lidar.timestamp)
        fixed, _ = load_deskewed(f.lidar, _slow)
        assert np.percentile(room.distance(T.transform(fixed)), 99) < 0.01
        assert np.percentile(room.distance(T.transform(raw)), 99) > 0.05


def test_two_cameras_one_map(tmp_path, room):
    """A map from two camera topics: database images of both, each scan used once (the
    same points as with one camera)."""
    from cloudvision_vps.mapstore.build import BuildOptions, build_map

    path = tmp_path / "two"
    rng = np.random.default_rng(5)
    with Bag(path, "sqlite") as b:
        b.write("/tf_static", TF, 1e-9, b.tf(0.0, [("velodyne", f"cam{k}_optical", _cam_extrinsic(k).inverse())
                                                  for k in range(2)]))
        for i, T_wc in enumerate(trajectory(4)):
            t = 10.0 + 0.1 * i
            T_wl = T_wc @ T_CAM_LIDAR
            b.write("/odom", "nav_msgs/msg/Odometry", t, b.odom(t, T_wl, child="velodyne"))
            b.write("/velodyne_points", PC2, t, b.cloud(t, room.scan(T_wl, seed=i)))
            for k in range(2):
                b.write(f"/cam{k}/camera_info", "sensor_msgs/msg/CameraInfo", t, b.info(t, f"cam{k}_optical", CAM))
                b.write(f"/cam{k}/image_raw", "sensor_msgs/msg/Image", t, b.image(
                    t, f"cam{k}_optical", rng.integers(0, 255, (CAM.height, CAM.width, 3), np.uint8), "rgb8"))
    both = read_recording(path, "rosbag", image_topic="/cam0/image_raw,/cam1/image_raw")
    one = read_recording(path, "rosbag", image_topic="/cam0/image_raw")
    assert len(both) == 2 * len(one) == 8
    opt = dict(every=1, covis_max_range=20.0)
    m2, m1 = build_map(both, BuildOptions(**opt)), build_map(one, BuildOptions(**opt))
    assert len(m2.images) == 8 and {im.name.split("/")[0] for im in m2.images} == {
        "cam0_image_raw", "cam1_image_raw"}
    assert len(m2.points) == len(m1.points)
    for im, f in zip(m2.images, both.frames):
        k = int(im.name[3])
        assert (im.T_map_cam @ _cam_extrinsic(k)).distance(f.lidar.T_world_lidar)[0] < 1e-6
