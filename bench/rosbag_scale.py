"""Peak memory and time of the rosbag reader on scout bags of real length.

    python bench/rosbag_scale.py generate --minutes 10 --out /tmp/h8/scout10.bag [--ros2]
    python bench/rosbag_scale.py read --bag /tmp/h8/scout10.bag [--reader new|old] [--every-image 10]
    python bench/rosbag_scale.py tf --samples 60000
    python bench/rosbag_scale.py run --dir /tmp/h8 --out bench/results/rosbag_scale.json

``generate`` writes a bag like a small robot's: a 10 Hz 32-beam spinning LiDAR (1024
columns, x y z intensity as float32, per-point time ``t`` as uint32 ns like Ouster, ring as
uint16: 24 bytes a point, 786 kB a scan), a 15 Hz 640x480 camera (``CompressedImage`` JPEG,
with ``CameraInfo``), ``/tf`` odom -> base_link at 100 Hz (60,000 samples in 10 minutes),
``/odom`` at 50 Hz and ``/tf_static`` (base_link -> lidar, camera). The scene is an analytic
20 x 12 x 4 m room ray-cast from the moving robot (the content does not matter for memory).

``read`` runs in a fresh process what a map build does with the recording: open it (pose
source tf, world frame odom), load every scan (deskewed, as the scans carry ``t``) and every
N-th image, then prints one JSON line: peak RSS (``ru_maxrss``), RSS after the imports, the
times. ``--reader old`` runs the reader as of commit 9331ec1 (before streaming), extracted
with ``git show`` into a temporary package. ``tf`` times single lookups in the new and the old
TfBuffer. ``run`` does all of it for a 1-minute and a 10-minute bag and writes the table.
Generated bags go to ``--dir`` (never the repository).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

OLD_COMMIT = "9331ec1"
BEAMS, COLUMNS, LIDAR_HZ, CAMERA_HZ, TF_HZ, ODOM_HZ = 32, 1024, 10, 15, 100, 50
ROOM_LO, ROOM_HI = np.array([-10.0, -6.0, 0.0]), np.array([10.0, 6.0, 4.0])


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _robot(t: float):
    """T_odom_base at time t: a slow loop in the room (0.5 m/s, 0.25 rad/s)."""
    from cloudvision_vps.geometry import Pose, so3_exp

    yaw = 0.25 * t
    return Pose(so3_exp(np.array([0, 0, yaw])), [4.0 * np.sin(0.125 * t), 2.0 * np.sin(0.25 * t), 0.0])


def _cast(origin, dirs):
    """Distance from ``origin`` inside the room box to its walls along unit ``dirs``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(dirs > 0, (ROOM_HI - origin) / dirs, np.inf)
        t_lo = np.where(dirs < 0, (ROOM_LO - origin) / dirs, np.inf)
    return np.minimum(t_hi, t_lo).min(axis=1)


def generate(out: Path, minutes: float, ros2: bool) -> dict:
    import cv2
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    from cloudvision_vps.geometry import Camera, Pose, so3_exp

    out.parent.mkdir(parents=True, exist_ok=True)
    ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    TF = "tf2_msgs/msg/TFMessage"
    if not ros2:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
        from rosbags.rosbag1 import Writer

        writer, ser = Writer(out), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        writer, ser = Writer(out, version=9), ts.serialize_cdr
    T = ts.types
    v1 = not ros2

    def header(t, frame):
        ns = int(round(t * 1e9))
        kw = dict(stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)
        if v1:
            kw["seq"] = 0
        return T["std_msgs/msg/Header"](**kw)

    def tfs(t, pairs):
        return T[TF](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=header(t, p), child_frame_id=c, transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=P.t[0], y=P.t[1], z=P.t[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](**dict(zip("xyzw", P.quat_xyzw())))))
            for p, c, P in pairs])

    cam = Camera.pinhole(640, 480, 500.0, 500.0, 319.5, 239.5)
    d = cam.to_ros_camera_info()
    up = (lambda k: k.upper()) if v1 else (lambda k: k.lower())
    info_kw = {up(k): np.array(d[k], float) for k in ("D", "K", "R", "P")}
    F = T["sensor_msgs/msg/PointField"]
    fields = [F(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate(["x", "y", "z", "intensity"])]
    fields += [F(name="t", offset=16, datatype=6, count=1), F(name="ring", offset=20, datatype=4, count=1)]
    ptype = np.dtype({"names": ["x", "y", "z", "intensity", "t", "ring"],
                      "formats": ["<f4"] * 4 + ["<u4", "<u2"], "offsets": [0, 4, 8, 12, 16, 20],
                      "itemsize": 24})
    el = np.radians(np.linspace(-22.5, 22.5, BEAMS))
    az = np.radians(np.arange(COLUMNS) * 360.0 / COLUMNS)
    E, A = np.meshgrid(el, az)  # column-major firing order
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    t_col = np.repeat(np.arange(COLUMNS) * (1e9 / LIDAR_HZ / COLUMNS), BEAMS).astype(np.uint32)
    rng = np.random.default_rng(0)
    jpegs = [cv2.imencode(".jpg", cv2.GaussianBlur(rng.integers(0, 255, (480, 640, 3), np.uint8), (0, 0), 2),
                          [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes() for _ in range(8)]
    T_base_lidar = Pose(np.eye(3), [0.2, 0.0, 1.0])
    R_cam_lidar = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float)
    T_base_cam = T_base_lidar @ Pose(R_cam_lidar, [0.0, -0.1, 0.05]).inverse()
    dur = 60.0 * minutes
    t0 = 1_700_000_000.0
    events = []  # (time, kind)
    for hz, kind in ((LIDAR_HZ, "scan"), (CAMERA_HZ, "image"), (TF_HZ, "tf"), (ODOM_HZ, "odom")):
        events += [(t0 + k / hz, kind) for k in range(int(dur * hz))]
    events.sort()
    conns = {}

    def write(topic, msgtype, t, msg):
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        writer.write(conns[topic], int(round(t * 1e9)), ser(msg, msgtype))

    start = time.perf_counter()
    with writer:
        write("/tf_static", TF, t0, tfs(t0, [("base_link", "lidar", T_base_lidar),
                                             ("base_link", "camera_optical", T_base_cam)]))
        k_img = 0
        for t, kind in events:
            rel = t - t0
            if kind == "tf":
                write("/tf", TF, t, tfs(t, [("odom", "base_link", _robot(rel))]))
            elif kind == "odom":
                P = _robot(rel)
                G = T
                pose = G["geometry_msgs/msg/PoseWithCovariance"](pose=G["geometry_msgs/msg/Pose"](
                    position=G["geometry_msgs/msg/Point"](x=P.t[0], y=P.t[1], z=P.t[2]),
                    orientation=G["geometry_msgs/msg/Quaternion"](**dict(zip("xyzw", P.quat_xyzw())))),
                    covariance=np.zeros(36))
                z3 = G["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
                tw = G["geometry_msgs/msg/TwistWithCovariance"](
                    twist=G["geometry_msgs/msg/Twist"](linear=z3, angular=z3), covariance=np.zeros(36))
                write("/odom", "nav_msgs/msg/Odometry", t, G["nav_msgs/msg/Odometry"](
                    header=header(t, "odom"), child_frame_id="base_link", pose=pose, twist=tw))
            elif kind == "scan":
                T_ol = _robot(rel) @ T_base_lidar
                r = _cast(T_ol.t, dirs @ T_ol.R.T) + rng.normal(0, 0.01, len(dirs))
                rec = np.zeros(len(dirs), ptype)
                p = dirs * r[:, None]
                rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
                rec["intensity"], rec["t"] = 100.0, t_col
                rec["ring"] = np.tile(np.arange(BEAMS), COLUMNS)
                write("/lidar/points", "sensor_msgs/msg/PointCloud2", t, T["sensor_msgs/msg/PointCloud2"](
                    header=header(t, "lidar"), height=BEAMS, width=COLUMNS, fields=fields,
                    is_bigendian=False, point_step=24, row_step=24 * COLUMNS,
                    data=rec.view(np.uint8).reshape(-1), is_dense=True))
            else:
                RoI = T["sensor_msgs/msg/RegionOfInterest"]
                write("/camera/camera_info", "sensor_msgs/msg/CameraInfo", t, T["sensor_msgs/msg/CameraInfo"](
                    header=header(t, "camera_optical"), height=480, width=640, distortion_model="plumb_bob",
                    binning_x=0, binning_y=0, roi=RoI(x_offset=0, y_offset=0, height=0, width=0,
                                                      do_rectify=False), **info_kw))
                write("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t,
                      T["sensor_msgs/msg/CompressedImage"](header=header(t, "camera_optical"), format="jpeg",
                                                           data=np.frombuffer(jpegs[k_img % 8], np.uint8)))
                k_img += 1
    size = sum(f.stat().st_size for f in ([out] if out.is_file() else out.rglob("*")) if f.is_file())
    return {"bag": str(out), "minutes": minutes, "bytes": size, "generate_s": round(time.perf_counter() - start, 1),
            "scans": int(dur * LIDAR_HZ), "images": int(dur * CAMERA_HZ), "tf_samples": int(dur * TF_HZ)}


def _old_readers() -> str:
    """The reader before streaming (commit OLD_COMMIT) as package ``oldreaders`` in a temporary
    folder (its common/recording modules are unchanged since): -> the folder for sys.path."""
    import tempfile

    root = Path(tempfile.mkdtemp(prefix="h8-oldreaders-"))
    pkg = root / "oldreaders"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    repo = Path(__file__).resolve().parents[1]
    for name in ("rosbag", "tf", "common", "recording"):
        src = subprocess.run(["git", "show", f"{OLD_COMMIT}:mapstore/readers/{name}.py"], cwd=repo,
                             check=True, capture_output=True, text=True).stdout
        (pkg / f"{name}.py").write_text(src)
    return str(root)


def read(bag: Path, reader: str, every_image: int) -> dict:
    import cv2  # noqa: F401  (the imports a build has, counted in rss_after_imports)
    import rosbags.highlevel  # noqa: F401

    if reader == "old":
        sys.path.insert(0, _old_readers())
        from oldreaders.rosbag import read_rosbag
    else:
        from cloudvision_vps.mapstore.readers.rosbag import read_rosbag
    rss_imports = _rss_mib()
    t = time.perf_counter()
    rec = read_rosbag(bag, pose_source="tf", world_frame="odom")
    t_open = time.perf_counter() - t
    rss_open = _rss_mib()
    t = time.perf_counter()
    n_pts, n_img_bytes = 0, 0
    for i, f in enumerate(rec.frames):
        pts, _ = f.lidar.load()
        n_pts += len(pts)
        if i % every_image == 0:
            n_img_bytes += len(f.load_image())
    t_load = time.perf_counter() - t
    return {"reader": reader, "bag": str(bag), "frames": len(rec), "points": n_pts,
            "image_bytes": n_img_bytes, "deskew": rec.metadata.get("deskew"),
            "open_s": round(t_open, 1), "load_s": round(t_load, 1),
            "rss_after_imports_mib": round(rss_imports), "peak_rss_after_open_mib": round(rss_open),
            "peak_rss_mib": round(_rss_mib())}


def tf_bench(samples: int) -> dict:
    from types import SimpleNamespace as NS

    from cloudvision_vps.mapstore.readers.tf import TfBuffer

    sys.path.insert(0, _old_readers())
    from oldreaders.tf import TfBuffer as OldTfBuffer

    def tr(t):
        P = _robot(t)
        q = P.quat_xyzw()
        return NS(header=NS(frame_id="odom", stamp=NS(sec=int(t), nanosec=int((t % 1) * 1e9))),
                  child_frame_id="base_link", transform=NS(
                      translation=NS(x=P.t[0], y=P.t[1], z=P.t[2]), rotation=NS(x=q[0], y=q[1], z=q[2], w=q[3])))

    msgs = [tr(k / TF_HZ) for k in range(samples)]
    out = {"samples": samples}
    q = np.random.default_rng(0).uniform(1.0, (samples - 1) / TF_HZ, 200)
    for name, cls, n in (("new", TfBuffer, 200), ("old", OldTfBuffer, 20)):
        buf = cls()
        buf.add(msgs, static=False)
        buf.lookup("odom", "base_link", float(q[0]))  # the one sort of the new buffer
        t = time.perf_counter()
        for x in q[:n]:
            buf.lookup("odom", "base_link", float(x))
        out[f"{name}_lookup_ms"] = round(1e3 * (time.perf_counter() - t) / n, 4)
    return out


def _sub(*args) -> dict:
    res = subprocess.run([sys.executable, __file__, *args], check=True, capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def run(folder: Path, out: Path | None) -> dict:
    rows = {"loadavg_start": open("/proc/loadavg").read().split()[:3]}
    for minutes in (1, 10):
        bag = folder / f"scout{minutes}.bag"
        if not bag.exists():
            rows[f"generate_{minutes}min"] = _sub("generate", "--minutes", str(minutes), "--out", str(bag))
        rows[f"new_{minutes}min"] = _sub("read", "--bag", str(bag), "--reader", "new")
    rows["old_1min"] = _sub("read", "--bag", str(folder / "scout1.bag"), "--reader", "old")
    rows["tf_60k"] = _sub("tf", "--samples", "60000")
    rows["loadavg_end"] = open("/proc/loadavg").read().split()[:3]
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(rows, indent=1) + "\n")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--minutes", type=float, default=10.0)
    g.add_argument("--out", type=Path, required=True)
    g.add_argument("--ros2", action="store_true")
    r = sub.add_parser("read")
    r.add_argument("--bag", type=Path, required=True)
    r.add_argument("--reader", choices=("new", "old"), default="new")
    r.add_argument("--every-image", type=int, default=10)
    t = sub.add_parser("tf")
    t.add_argument("--samples", type=int, default=60_000)
    a = sub.add_parser("run")
    a.add_argument("--dir", type=Path, default=Path("/tmp/h8"))
    a.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.cmd == "generate":
        res = generate(args.out, args.minutes, args.ros2)
    elif args.cmd == "read":
        res = read(args.bag, args.reader, args.every_image)
    elif args.cmd == "tf":
        res = tf_bench(args.samples)
    else:
        res = run(args.dir, args.out)
    sys.stdout.write(json.dumps(res) + "\n")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
