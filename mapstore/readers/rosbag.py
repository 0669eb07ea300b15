"""ROS1 (``.bag``) and ROS2 (sqlite3 / mcap folders) bags through ``rosbags.highlevel.AnyReader``.

Topics (auto-detected when there is exactly one of the type, else name them):
``sensor_msgs/PointCloud2`` scans, ``sensor_msgs/Image`` or ``CompressedImage`` images,
``sensor_msgs/CameraInfo`` intrinsics. One frame is made per scan, with the image nearest in
time (within ``max_dt``).

Poses (``pose_source``): ``odom`` (``nav_msgs/Odometry``: the pose of its child frame, moved to
the LiDAR frame through tf_static when the frames differ), ``tf`` (``world_frame`` -> LiDAR frame
through /tf and /tf_static, interpolated at each stamp), ``none`` (estimate them, e.g. kiss-icp),
or a TUM file path (the LiDAR's trajectory). Camera poses are the LiDAR poses interpolated on
SE(3) at the image stamps, moved through the extrinsic ``T_cam_lidar``: from tf_static (camera
frame = the image's ``header.frame_id``) or given.

Messages are read once at open time (stamps); the raw bytes of scans and images are kept and
decoded on ``load()``.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, interpolate_poses

from .common import nearest_index, read_tum_trajectory
from .recording import Frame, LidarScan, Recording, RecordingError
from .tf import TfBuffer, pose_from_ros

log = logging.getLogger(__name__)

CLOUD = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
CIMAGE = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
ODOM = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
_PC2_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def stamp(msg) -> float:
    s = msg.header.stamp
    return float(s.sec) + 1e-9 * float(s.nanosec)


def pointcloud2_to_xyzi(msg, where: str) -> tuple[np.ndarray, np.ndarray | None]:
    """sensor_msgs/PointCloud2 -> ((N, 3) float32 finite points, (N,) float32 intensity|None)."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise RecordingError(where, f"PointCloud2 lacks x/y/z fields (has {sorted(fields)})")
    end = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for n in ("x", "y", "z", "intensity"):
        if n in fields:
            f = fields[n]
            if f.datatype not in _PC2_TYPES:
                raise RecordingError(where, f"field {n} has unknown datatype {f.datatype}")
            names.append(n)
            formats.append(end + _PC2_TYPES[f.datatype])
            offsets.append(f.offset)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    n_pts = msg.width * msg.height
    data = np.asarray(msg.data, dtype=np.uint8)
    if n_pts == 0:
        raise RecordingError(where, "scan is empty")
    if msg.row_step * msg.height > data.size or msg.point_step * msg.width > msg.row_step:
        raise RecordingError(where, f"PointCloud2 data has {data.size} bytes, header needs "
                             f"{msg.row_step * msg.height}")
    rows = data[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)
    rows = np.ascontiguousarray(rows[:, : msg.point_step * msg.width]).reshape(-1)
    arr = rows.view(dt)
    pts = np.stack([arr["x"], arr["y"], arr["z"]], -1).astype(np.float32)
    ok = np.all(np.isfinite(pts), axis=1)
    inten = arr["intensity"].astype(np.float32)[ok] if "intensity" in names else None
    if not np.any(ok):
        raise RecordingError(where, "scan has no finite points")
    return pts[ok], inten


def image_msg_to_bytes(msg, msgtype: str, where: str) -> bytes:
    """Image -> PNG bytes (RGB/BGR/mono 8 bit); CompressedImage -> its encoded bytes."""
    import cv2

    if msgtype == CIMAGE:
        return bytes(msg.data)
    enc = msg.encoding.lower()
    chans = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}
    if enc not in chans:
        raise RecordingError(where, f"unsupported image encoding {msg.encoding!r}; valid: {sorted(chans)}")
    c = chans[enc]
    buf = np.asarray(msg.data, dtype=np.uint8)
    if buf.size < msg.step * msg.height:
        raise RecordingError(where, "image data shorter than step * height")
    img = buf[: msg.step * msg.height].reshape(msg.height, msg.step)[:, : msg.width * c]
    img = img.reshape(msg.height, msg.width, c) if c > 1 else img.reshape(msg.height, msg.width)
    if enc.startswith("rgb"):
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA if c == 4 else cv2.COLOR_RGB2BGR)
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise RecordingError(where, "cannot encode image as PNG")
    return png.tobytes()


def _pick_topic(conns, types: tuple[str, ...], given: str | None, what: str, path: Path) -> str | None:
    cands = sorted({c.topic for c in conns if c.msgtype in types})
    if given:
        if given not in {c.topic for c in conns}:
            raise RecordingError(path, f"topic {given!r} not in the bag (has {sorted({c.topic for c in conns})})")
        return given
    if len(cands) > 1:
        raise RecordingError(path, f"several {what} topics {cands}: name one")
    return cands[0] if cands else None


def read_rosbag(
    path: str | Path, cloud_topic: str | None = None, image_topic: str | None = None,
    info_topic: str | None = None, odom_topic: str | None = None, pose_source: str = "auto",
    world_frame: str | None = None, T_cam_lidar: Pose | None = None, camera: Camera | None = None,
    max_dt: float = 0.05,
) -> Recording:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "bag not found")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for unreadable bags
        raise RecordingError(path, f"cannot open bag: {exc}") from None
    try:
        conns = reader.connections
        t_cloud = _pick_topic(conns, (CLOUD,), cloud_topic, "PointCloud2", path)
        t_img = _pick_topic(conns, (IMAGE, CIMAGE), image_topic, "image", path)
        t_info = _pick_topic(conns, (INFO,), info_topic, "CameraInfo", path)
        t_odom = _pick_topic(conns, (ODOM,), odom_topic, "Odometry", path)
        if t_cloud is None or t_img is None:
            raise RecordingError(path, "bag needs a PointCloud2 and an image topic")
        tf = TfBuffer()
        clouds, images, odom, info, img_type = [], [], [], None, None
        wanted = [c for c in conns if c.topic in {t_cloud, t_img, t_info, t_odom} or c.msgtype == TF]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == TF:
                tf.add(msg.transforms, static=conn.topic.endswith("tf_static"))
            elif conn.topic == t_cloud:
                clouds.append((stamp(msg), msg.header.frame_id, raw, conn.msgtype))
            elif conn.topic == t_img:
                images.append((stamp(msg), msg.header.frame_id, raw, conn.msgtype))
                img_type = conn.msgtype
            elif conn.topic == t_info and info is None:
                info = msg
            elif conn.topic == t_odom:
                odom.append((stamp(msg), msg.header.frame_id, msg.child_frame_id,
                             pose_from_ros(msg.pose.pose.position, msg.pose.pose.orientation)))
        decode = _decoder(reader.typestore, reader.is2)
    finally:
        reader.close()
    if not clouds:
        raise RecordingError(f"{path}:{t_cloud}", "no scans")
    if not images:
        raise RecordingError(f"{path}:{t_img}", "no images")
    clouds.sort(key=lambda m: m[0])
    images.sort(key=lambda m: m[0])
    lidar_frame, cam_frame = clouds[0][1], images[0][1]

    # ---- camera
    if camera is None:
        if info is None:
            raise RecordingError(path, "no CameraInfo topic and no camera given")
        try:
            camera = Camera.from_ros_camera_info(info)
        except ValueError as exc:
            raise RecordingError(f"{path}:{t_info}", str(exc)) from None
    # ---- extrinsic
    if T_cam_lidar is None:
        T_cam_lidar = tf.lookup(cam_frame, lidar_frame, None)
        if T_cam_lidar is None:
            raise RecordingError(path, f"no tf_static chain {cam_frame} <- {lidar_frame} and no "
                                 "extrinsic given")
    # ---- LiDAR pose source: t -> T_world_lidar (None outside its time range)
    if pose_source == "auto":
        pose_source = "odom" if odom else ("tf" if world_frame else "none")
    pose_at = None
    if pose_source == "odom":
        if not odom:
            raise RecordingError(path, "pose source 'odom' but no Odometry messages")
        odom.sort(key=lambda m: m[0])
        child = odom[0][2]
        T_child_lidar = Pose.identity() if child == lidar_frame else tf.lookup(child, lidar_frame, None)
        if T_child_lidar is None:
            raise RecordingError(path, f"no tf_static chain {child} <- {lidar_frame} for the odometry")
        pose_at = _trajectory_lookup(np.array([o[0] for o in odom]),
                                     [o[3] @ T_child_lidar for o in odom])
    elif pose_source == "tf":
        if not world_frame:
            raise RecordingError(path, "pose source 'tf' needs a world frame")
        pose_at = lambda t: tf.lookup(world_frame, lidar_frame, t)  # noqa: E731
    elif pose_source != "none":
        tp, traj = read_tum_trajectory(Path(pose_source))
        pose_at = _trajectory_lookup(tp, traj)

    # ---- pair each scan with its nearest image
    t_scan = np.array([c[0] for c in clouds])
    t_img_arr = np.array([m[0] for m in images])
    j, dt = nearest_index(t_img_arr, t_scan)
    T_lidar_cam = T_cam_lidar.inverse()
    frames, dropped = [], 0
    for k, (ts, _, raw, mt) in enumerate(clouds):
        if dt[k] > max_dt:
            log.info("%s: scan at %.6f has no image within %.3f s; skipped", path, ts, max_dt)
            continue
        ti, _, iraw, imt = images[j[k]]
        T_wl = T_wc = None
        if pose_at is not None:
            T_wl, T_wl_img = pose_at(ts), pose_at(ti)
            if T_wl is None or T_wl_img is None:
                dropped += 1
                continue
            T_wc = T_wl_img @ T_lidar_cam
        where_c, where_i = f"{path}:{t_cloud}@{ts:.6f}", f"{path}:{t_img}@{ti:.6f}"
        frames.append(Frame(
            name=f"{ti:.6f}.{'jpg' if imt == CIMAGE else 'png'}", camera=camera,
            load_image=_lazy_image(decode, iraw, imt, where_i), T_world_cam=T_wc, timestamp=ti,
            lidar=LidarScan(load=_lazy_cloud(decode, raw, mt, where_c), T_cam_lidar=T_cam_lidar,
                            timestamp=ts, T_world_lidar=T_wl, source=where_c),
        ))
    if dropped:
        log.info("%s: %d frames outside the %s poses' time range; skipped", path, dropped, pose_source)
    if not frames:
        raise RecordingError(path, f"no scan has an image within {max_dt} s")
    return Recording(frames, str(path), "rosbag", {
        "cloud_topic": t_cloud, "image_topic": t_img, "pose_source": pose_source,
        "lidar_frame": lidar_frame, "camera_frame": cam_frame,
    })


def _trajectory_lookup(times: np.ndarray, poses: list[Pose], slack: float = 1e-3):
    """t -> pose interpolated on SE(3), or None more than ``slack`` s outside the samples."""
    order = np.argsort(times, kind="stable")
    times = np.asarray(times, np.float64)[order]
    poses = [poses[k] for k in order]
    keep = np.concatenate([[True], np.diff(times) > 0])
    times, poses = times[keep], [p for p, k in zip(poses, keep) if k]

    def at(t: float) -> Pose | None:
        if t < times[0] - slack or t > times[-1] + slack:
            return None
        if len(times) == 1:
            return poses[0]
        return interpolate_poses(times, poses, [float(np.clip(t, times[0], times[-1]))])[0]

    return at


def _decoder(typestore, is2: bool):
    """(raw, msgtype) -> message, with the bag's own types (kept after the reader closes)."""
    if is2:
        return typestore.deserialize_cdr
    return typestore.deserialize_ros1


def _lazy_cloud(decode, raw, msgtype, where):
    return lambda: pointcloud2_to_xyzi(decode(raw, msgtype), where)


def _lazy_image(decode, raw, msgtype, where):
    return lambda: image_msg_to_bytes(decode(raw, msgtype), msgtype, where)
