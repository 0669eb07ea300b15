"""ROS1 (``.bag``) and ROS2 (sqlite3 / mcap folders) bags through ``rosbags.highlevel.AnyReader``.

Topics (auto-detected when there is exactly one of the type, else name them):
``sensor_msgs/PointCloud2`` scans, ``sensor_msgs/Image`` or ``CompressedImage`` images (one
topic, or several: a list or a comma-separated string, one camera each), and for each image
topic its ``sensor_msgs/CameraInfo`` (the one in the same namespace, ``/ns/image_raw[/compressed]``
-> ``/ns/camera_info``, else the one with the image's frame_id; ``info_topic`` names them in
the order of the image topics). One frame is made per scan and camera, with that camera's image
nearest in time (within ``max_dt``); the frames of one scan share its ``LidarScan``.

Poses (``pose_source``): ``odom`` (``nav_msgs/Odometry``: the pose of its child frame, moved to
the LiDAR frame through tf_static when the frames differ), ``tf`` (``world_frame`` -> LiDAR frame
through /tf and /tf_static, interpolated at each stamp), ``none`` (estimate them, e.g. kiss-icp),
or a TUM file path (the LiDAR's trajectory). Camera poses are the LiDAR poses interpolated on
SE(3) at the image stamps, moved through the extrinsic ``T_cam_lidar``: from tf_static (camera
frame = the image's ``header.frame_id``) or given (a Pose, or {image topic: Pose}).

Deskew: when the scans carry per-point time (see ``rosmsg``) and the poses come from the bag
or a file, each scan is deskewed to its header stamp with a constant velocity taken from those
poses over the sweep (``deskew=False`` turns it off). With ``pose_source='none'`` the points
are returned as recorded; ``LidarScan.load_timed`` gives them with their per-point times and
``deskew.load_deskewed(scan, pose_at)`` deskews them with poses from elsewhere. (The map
builder's kiss-icp path does not use the times yet.)

Streaming: the bag is read once at open time for stamps, tf, odometry and CameraInfo only;
scans and images are read again from the bag, one message at a time, when a frame loads them
(``bagstream``), so memory does not grow with the length of the bag.
"""
from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .bagstream import BagStreams, index_bag, open_reader
from .common import nearest_index, read_tum_trajectory
from .recording import Frame, LidarScan, Recording, RecordingError
from .deskew import deskew as deskew_scan
from .rosmsg import decode_pointcloud2, image_to_bytes, time_field
from .tf import TfBuffer, Trajectory

log = logging.getLogger(__name__)

CLOUD = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
CIMAGE = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
ODOM = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"


def _topics_arg(value) -> list[str] | None:
    if value is None or value == "":
        return None
    if isinstance(value, str):
        return [t.strip() for t in value.split(",") if t.strip()]
    return list(value)


def _pick_topics(conns, types, given: list[str] | None, what: str, path: Path,
                 many: bool = False) -> list[str]:
    have = {c.topic for c in conns}
    if given:
        for g in given:
            if g not in have:
                raise RecordingError(path, f"topic {g!r} not in the bag (has {sorted(have)})")
        if len(given) > 1 and not many:
            raise RecordingError(path, f"give one {what} topic, got {given}")
        return given
    cands = sorted({c.topic for c in conns if c.msgtype in types})
    if len(cands) > 1:
        hint = " (several cameras: name them comma-separated)" if many else ""
        raise RecordingError(path, f"several {what} topics {cands}: name one{hint}")
    return cands


def _namespace(topic: str) -> str:
    t = topic[: -len("/compressed")] if topic.endswith("/compressed") else topic
    return t.rsplit("/", 1)[0]


def _label(topic: str) -> str:
    return re.sub(r"[^A-Za-z0-9_+=@,-]", "_", topic.strip("/")) or "camera"


def _match_infos(img_topics, img_frames, info_msgs: dict, given, path) -> dict[str, str | None]:
    """image topic -> its CameraInfo topic (None when there is none)."""
    if given:
        if len(given) != len(img_topics):
            raise RecordingError(path, f"{len(given)} CameraInfo topics for {len(img_topics)} "
                                 "image topics: give one per image topic, in the same order")
        return dict(zip(img_topics, given))
    out = {}
    for topic in img_topics:
        same_ns = [t for t in info_msgs if _namespace(t) == _namespace(topic)]
        same_frame = [t for t, m in info_msgs.items()
                      if m.header.frame_id.lstrip("/") == img_frames[topic].lstrip("/")]
        if len(same_ns) == 1:
            out[topic] = same_ns[0]
        elif len(same_frame) == 1:
            out[topic] = same_frame[0]
        elif len(img_topics) == 1 and len(info_msgs) == 1:
            out[topic] = next(iter(info_msgs))
        else:
            out[topic] = None
    return out


def _per_camera(value, topics: list[str], what: str, path: Path) -> dict:
    """A single value (one camera only) or {topic: value} -> {topic: value or None}."""
    if value is None:
        return {t: None for t in topics}
    if isinstance(value, dict):
        unknown = set(value) - set(topics)
        if unknown:
            raise RecordingError(path, f"{what} given for topics not read: {sorted(unknown)}")
        return {t: value.get(t) for t in topics}
    if len(topics) > 1:
        raise RecordingError(path, f"one {what} for {len(topics)} cameras: give {{topic: {what}}}")
    return {topics[0]: value}


def read_rosbag(
    path: str | Path, cloud_topic: str | None = None, image_topic=None,
    info_topic=None, odom_topic: str | None = None, pose_source: str = "auto",
    world_frame: str | None = None, T_cam_lidar=None, camera=None,
    max_dt: float = 0.05, deskew: bool = True,
) -> Recording:
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "bag not found")
    reader = open_reader(path)
    try:
        conns = reader.connections
        t_cloud = _pick_topics(conns, (CLOUD,), _topics_arg(cloud_topic), "PointCloud2", path)
        t_imgs = _pick_topics(conns, (IMAGE, CIMAGE), _topics_arg(image_topic), "image", path, True)
        infos = _topics_arg(info_topic)
        t_odom = _pick_topics(conns, (ODOM,), _topics_arg(odom_topic), "Odometry", path)
        if not t_cloud or not t_imgs:
            raise RecordingError(path, "bag needs a PointCloud2 and an image topic")
        t_cloud, t_odom = t_cloud[0], (t_odom[0] if t_odom else None)
        types = {c.topic: c.msgtype for c in conns}
        info_all = {c.topic for c in conns if c.msgtype == INFO} | set(infos or [])
        tf, odom, info_msgs, first_img = TfBuffer(), Trajectory(), {}, {}

        def on_small(topic, msgtype, msg):
            if msgtype == TF:
                tf.add(msg.transforms, static=topic.endswith("tf_static"))
            elif topic == t_odom:
                s = msg.header.stamp
                if not odom.frames:
                    odom.frames = (msg.header.frame_id, msg.child_frame_id)
                odom.add_ros(float(s.sec) + 1e-9 * float(s.nanosec), msg.pose.pose.position,
                             msg.pose.pose.orientation)
            elif topic in info_all and topic not in info_msgs:
                info_msgs[topic] = msg

        small = {c.topic for c in conns if c.msgtype == TF} | info_all | ({t_odom} if t_odom else set())
        index = index_bag(reader, {t: types[t] for t in [t_cloud, *t_imgs]}, small, on_small)
    finally:
        reader.close()
    streams = BagStreams(path, index)
    scans = index[t_cloud]
    if not len(scans):
        raise RecordingError(f"{path}:{t_cloud}", "no scans")
    for t in t_imgs:
        if not len(index[t]):
            raise RecordingError(f"{path}:{t}", "no images")
    lidar_frame = scans.frame_id

    # ---- cameras and extrinsics, per image topic
    img_frames = {t: index[t].frame_id for t in t_imgs}
    info_of = _match_infos(t_imgs, img_frames, info_msgs, infos, path)
    cams = _per_camera(camera, t_imgs, "camera", path)
    extr = _per_camera(T_cam_lidar, t_imgs, "T_cam_lidar", path)
    for t in t_imgs:
        if cams[t] is None:
            if info_of[t] is None or info_of[t] not in info_msgs:
                raise RecordingError(path, f"no CameraInfo for {t} and no camera given")
            try:
                cams[t] = Camera.from_ros_camera_info(info_msgs[info_of[t]])
            except ValueError as exc:
                raise RecordingError(f"{path}:{info_of[t]}", str(exc)) from None
        if extr[t] is None:
            extr[t] = tf.lookup(img_frames[t], lidar_frame, None)
            if extr[t] is None:
                raise RecordingError(path, f"no tf_static chain {img_frames[t]} <- {lidar_frame} "
                                     f"for {t} and no extrinsic given")

    # ---- LiDAR pose source: t -> T_world_lidar (None outside its time range)
    if pose_source == "auto":
        pose_source = "odom" if len(odom) else ("tf" if world_frame else "none")
    pose_at = None
    if pose_source == "odom":
        if not len(odom):
            raise RecordingError(path, "pose source 'odom' but no Odometry messages")
        child = odom.frames[1]
        T_child_lidar = Pose.identity() if child == lidar_frame else tf.lookup(child, lidar_frame, None)
        if T_child_lidar is None:
            raise RecordingError(path, f"no tf_static chain {child} <- {lidar_frame} for the odometry")
        pose_at = odom.then(T_child_lidar)
    elif pose_source == "tf":
        if not world_frame:
            raise RecordingError(path, "pose source 'tf' needs a world frame")
        pose_at = lambda t: tf.lookup(world_frame, lidar_frame, t)  # noqa: E731
    elif pose_source != "none":
        tp, traj = read_tum_trajectory(Path(pose_source))
        pose_at = Trajectory.from_poses(tp, traj).at

    # ---- per-point time: from the first scan's fields; the first images decode (or the
    # encoding is refused now rather than half-way through a build)
    tfield = time_field(streams.message(t_cloud, 0))
    for t in t_imgs:
        image_to_bytes(streams.message(t, 0), index[t].msgtype == CIMAGE, f"{path}:{t}")
    deskew_with = pose_at if (deskew and tfield and pose_at is not None) else None

    # ---- one LidarScan per scan, one frame per scan and camera
    pairs = {t: nearest_index(index[t].stamps, scans.stamps) for t in t_imgs}
    single = len(t_imgs) == 1
    frames, dropped, unpaired = [], 0, 0
    for k, ts in enumerate(scans.stamps):
        ts = float(ts)
        T_wl = pose_at(ts) if pose_at is not None else None
        if pose_at is not None and T_wl is None:
            dropped += 1
            continue
        where_c = f"{path}:{t_cloud}@{ts:.6f}"
        load = _cloud_loader(streams, t_cloud, k, ts, where_c, deskew_with)
        timed = _timed_loader(streams, t_cloud, k, ts, where_c) if tfield else None
        for t in t_imgs:
            j, dt = pairs[t][0][k], pairs[t][1][k]
            if dt > max_dt:
                unpaired += 1
                continue
            ti = float(index[t].stamps[j])
            T_wc = None
            if pose_at is not None:
                T_wl_img = pose_at(ti)
                if T_wl_img is None:
                    dropped += 1
                    continue
                T_wc = T_wl_img @ extr[t].inverse()
            # the frames of one scan (one per camera) share its loader: one scan, read once
            scan = LidarScan(load=load, T_cam_lidar=extr[t], timestamp=ts, T_world_lidar=T_wl,
                             source=where_c, load_timed=timed)
            ext = "jpg" if index[t].msgtype == CIMAGE else "png"
            name = f"{ti:.6f}.{ext}" if single else f"{_label(t)}/{ti:.6f}.{ext}"
            frames.append(Frame(
                name=name, camera=cams[t], T_world_cam=T_wc, timestamp=ti, lidar=scan,
                load_image=_image_loader(streams, t, int(j), index[t].msgtype == CIMAGE,
                                         f"{path}:{t}@{ti:.6f}"),
            ))
    if unpaired:
        log.info("%s: %d scan/camera pairs have no image within %.3f s; skipped", path, unpaired, max_dt)
    if dropped:
        log.info("%s: %d frames outside the %s poses' time range; skipped", path, dropped, pose_source)
    if not frames:
        raise RecordingError(path, f"no scan has an image within {max_dt} s")
    return Recording(frames, str(path), "rosbag", {
        "cloud_topic": t_cloud, "image_topic": t_imgs[0] if single else list(t_imgs),
        "pose_source": pose_source, "lidar_frame": lidar_frame,
        "camera_frame": img_frames[t_imgs[0]] if single else [img_frames[t] for t in t_imgs],
        "point_time_field": tfield, "deskew": bool(deskew_with),
        "num_scans": len(scans), "tf_samples": tf.num_samples(),
    })


def _cloud_loader(streams: BagStreams, topic: str, k: int, ts: float, where: str, pose_at):
    def load():
        c = decode_pointcloud2(streams.message(topic, k), where, stamp=ts)
        pts = c.points
        if pose_at is not None and c.times is not None:
            pts = deskew_scan(pts, ts + c.times, pose_at, ts, where)
        return pts, c.intensity

    return load


def _timed_loader(streams: BagStreams, topic: str, k: int, ts: float, where: str):
    def load():
        c = decode_pointcloud2(streams.message(topic, k), where, stamp=ts)
        if c.times is None:
            raise RecordingError(where, "scan has no per-point time (the first scan had)")
        return c.points, c.intensity, ts + c.times

    return load


def _image_loader(streams: BagStreams, topic: str, j: int, compressed: bool, where: str):
    return lambda: image_to_bytes(streams.message(topic, j), compressed, where)[0]
