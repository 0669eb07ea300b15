"""``cloudvision map build | info | show``: build maps from scout recordings and look at them.

Only light modules are imported here; the readers and the builder load on use.
"""
from __future__ import annotations

import argparse
import json
import resource
import time

GROUP_HELP = "build, inspect, upload and list maps"
FORMATS = ("kitti", "7scenes", "tum-rgbd", "rosbag", "folder")


def _floats(text: str, n: int | None, what: str) -> list[float]:
    from cloudvision_vps.errors import UsageError

    try:
        v = [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise UsageError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(v) != n:
        raise UsageError(f"{what}: expected {n} numbers, got {len(v)}")
    return v


def _reader_options(args) -> dict:
    from cloudvision_vps.errors import UsageError as CommandError  # bad flag combinations
    from cloudvision_vps.geometry import Pose
    from cloudvision_vps.mapstore.readers.common import parse_camera_spec

    opts: dict = {}
    fmt = args.format
    if args.depth_intrinsics:
        if fmt not in ("7scenes", "tum-rgbd"):
            raise CommandError("--depth-intrinsics applies to 7scenes and tum-rgbd only")
        opts["depth_intrinsics"] = tuple(_floats(args.depth_intrinsics, 4, "--depth-intrinsics"))
    if args.pose_file:
        if fmt == "7scenes":
            raise CommandError("--pose-file is not supported for 7scenes (poses are per frame)")
        if fmt == "rosbag":
            opts["pose_source"] = args.pose_file
        else:
            opts["poses"] = args.pose_file
    if args.camera:
        # the image size comes from the recording: read it without the override first
        from cloudvision_vps.mapstore.readers import read_recording

        probe = read_recording(args.source, fmt, **{k: v for k, v in opts.items()})
        w, h = probe.frames[0].camera.size
        key = {"7scenes": "color_camera"}.get(fmt, "camera")
        opts[key] = parse_camera_spec(args.camera, w, h)
    if fmt == "rosbag":
        for name in ("cloud_topic", "image_topic", "info_topic", "odom_topic", "world_frame"):
            if getattr(args, name):
                opts[name] = getattr(args, name)
        if args.bag_poses and not args.pose_file:
            opts["pose_source"] = args.bag_poses
        if args.extrinsic:
            v = _floats(args.extrinsic, 7, "--extrinsic")
            import numpy as np

            opts["T_cam_lidar"] = Pose.from_quat_xyzw(np.array(v[3:]), np.array(v[:3]))
    return opts


def cmd_build(args: argparse.Namespace) -> int:
    from cloudvision_vps.errors import CommandError, UsageError
    from cloudvision_vps.mapstore.build import BuildOptions, build_map
    from cloudvision_vps.mapstore.format import MapFormatError, write_map
    from cloudvision_vps.mapstore.readers import RecordingError, read_recording

    from pathlib import Path

    t0 = time.perf_counter()
    if Path(args.out).exists() and not args.overwrite:
        raise UsageError(f"{args.out} already exists (use --overwrite to replace it)")
    opt = BuildOptions(
        frames=args.frames, every=args.every, min_dist=args.min_dist, min_angle=args.min_angle,
        db_list=args.db_list, voxel=args.voxel, raw=args.raw, poses=args.poses,
        min_range=args.min_range, max_range=args.max_range, outlier_removal=args.outliers,
        flying_threshold=None if args.no_flying_filter else args.flying_threshold,
        remove_dynamic=not args.keep_moving, calibration=args.calibration, progress=args.progress,
        pose_check=not args.no_pose_check, depth_time_offset=args.depth_time_offset,
    )
    try:
        rec = read_recording(args.source, args.format, **_reader_options(args))
        if args.poses == "given" and not rec.has_poses:
            raise UsageError(f"{args.source}: the recording has no poses; use --poses kiss-icp "
                               "or --pose-file")
        m = build_map(rec, opt)
        out = write_map(m, args.out, overwrite=args.overwrite)
    except RecordingError as exc:  # the recording named on the command line: exit 2
        raise UsageError(str(exc)) from None
    except (MapFormatError, OSError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    s = opt.stats
    if args.json:
        print(json.dumps({"map": str(out), **s, "poses": args.poses,
                          "covis_entries": int(m.covis_indptr[-1]), "peak_mib": round(peak_mb),
                          "time_s": round(time.perf_counter() - t0, 2)}, indent=2, default=str))
        return 0
    print(f"map written to {out}")
    print(f"  frames {s['num_frames']}  points {s['num_points']:,}  database images "
          f"{s['num_images']}  co-visibility entries {int(m.covis_indptr[-1]):,}")
    print(f"  voxel {s['voxel']} m  poses {args.poses}  time {time.perf_counter() - t0:.1f} s "
          f"(points {s['points_s']:.1f} s, co-visibility {s['covis_s']:.1f} s)  peak memory "
          f"{peak_mb:.0f} MiB")
    cal = m.metadata.get("calibration_refinement")
    if cal and "error" in cal:
        print(f"  calibration refinement not run: {cal['error']}")
    elif cal:
        print(f"  calibration refinement {'applied' if cal['applied'] else 'NOT applied'} "
              f"({cal['rule']}): held-out median {cal['holdout_median_before_px']:.2f} -> "
              f"{cal['holdout_median_after_px']:.2f} px over {cal['holdout_observations']} "
              f"observations; camera {cal['camera_after']['model']} "
              f"{[round(x, 4) for x in cal['camera_after']['params']]}, extrinsic correction "
              f"{1000 * cal['delta_t_m']:.1f} mm / {cal['delta_r_deg']:.2f} deg "
              f"({s.get('calibration_s', 0):.0f} s)")
    pc = m.metadata.get("pose_consistency")
    if pc:
        print(f"  pose noise (database frames' range data registered to their neighbours): "
              f"RMS {1000 * pc['rms_t_m']:.1f} mm / {pc['rms_r_deg']:.2f} deg over {pc['frames']} "
              f"frames ({s.get('pose_check_s', 0):.0f} s; the engine adds it to its covariance)")
    if s.get("dynamic"):
        d = s["dynamic"]
        print(f"  moving objects: {d['dynamic_removed']:,} of {d['points_in']:,} points removed "
              f"(seen through by other scans), {d.get('covis_dropped', 0):,} co-visibility entries "
              f"dropped ({s.get('dynamic_s', d['time_s']):.1f} s; --keep-moving keeps them)")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from cloudvision_vps.errors import UsageError as CommandError  # the map named: exit 2
    from cloudvision_vps.mapstore.format import MapFormatError, read_map

    try:
        m = read_map(args.map, verify=not args.no_verify, load_images=False)
    except (MapFormatError, FileNotFoundError, OSError) as exc:
        raise CommandError(str(exc)) from None
    import numpy as np

    lo, hi = m.bounds()
    per = np.diff(m.covis_indptr)
    info = {
        "path": str(args.map), "points": m.num_points, "images": m.num_images,
        "bounds_min": [round(float(x), 3) for x in lo], "bounds_max": [round(float(x), 3) for x in hi],
        "covisibility": {"entries": int(m.covis_indptr[-1]),
                         "per_image_min": int(per.min()) if len(per) else 0,
                         "per_image_median": float(np.median(per)) if len(per) else 0,
                         "per_image_max": int(per.max()) if len(per) else 0},
        "cameras": sorted({repr(im.camera) for im in m.images}),
        "has_colors": m.colors is not None, "has_intensity": m.intensity is not None,
        "metadata": m.metadata,
    }
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    print(f"map {args.map}")
    print(f"  points {m.num_points:,}  images {m.num_images}  co-visibility entries "
          f"{info['covisibility']['entries']:,} (per image {info['covisibility']['per_image_min']}"
          f"..{info['covisibility']['per_image_max']}, median {info['covisibility']['per_image_median']:g})")
    print(f"  bounds  min {info['bounds_min']}  max {info['bounds_max']}")
    for c in info["cameras"]:
        print(f"  camera  {c}")
    print(f"  metadata {json.dumps(m.metadata, default=str)[:2000]}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from cloudvision_vps.errors import UsageError as CommandError  # inputs and arguments: 2
    from cloudvision_vps.mapstore.format import MapFormatError, read_map

    try:
        m = read_map(args.map, load_images=args.overlay is not None)
    except (MapFormatError, FileNotFoundError, OSError) as exc:
        raise CommandError(str(exc)) from None
    from cloudvision_vps.mapstore.build.render import bev_png, overlay_png

    if args.overlay is not None:
        if not 0 <= args.overlay < m.num_images:
            raise UsageError(f"--overlay {args.overlay}: the map has {m.num_images} images")
        out = overlay_png(m, args.overlay, args.out)
    else:
        out = bev_png(m, args.out)
    print(json.dumps({"out": str(out)}) if args.json else f"wrote {out}")
    return 0


def register(cli) -> None:
    p = cli.command("build", cmd_build, "build a map from a scout recording", group="map",
                    group_help=GROUP_HELP, extra="mapping")
    p.add_argument("source", help="recording folder or bag")
    p.add_argument("--format", required=True, choices=FORMATS,
                   help="kitti: KITTI odometry layout (velodyne/, image_2/, calib.txt, poses); "
                        "7scenes: Microsoft 7-Scenes (frame-*.color.png/.depth.png/.pose.txt); "
                        "tum-rgbd: TUM RGB-D (rgb.txt, depth.txt, groundtruth.txt); rosbag: a "
                        "ROS 1 .bag or ROS 2 bag folder (PointCloud2 + Image + CameraInfo, poses "
                        "from odometry or tf); folder: images/, clouds/, poses.txt, camera.txt")
    p.add_argument("--json", action="store_true", help="print the build statistics as JSON")
    p.add_argument("--out", required=True, help="map folder to write (atomic)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing map folder")
    g = p.add_argument_group("frames and database images")
    g.add_argument("--frames", help="A:B[:S] slice of the recording's frames")
    g.add_argument("--every", type=int, help="database = every N-th frame (all frames when no selection is given)")
    g.add_argument("--min-dist", type=float, default=0.0, help="database by motion: metres")
    g.add_argument("--min-angle", type=float, default=0.0, help="database by motion: degrees")
    g.add_argument("--db-list", help="file of database image names or frame indices")
    g = p.add_argument_group("poses and calibration")
    g.add_argument("--poses", choices=("given", "kiss-icp"), default="given",
                   help="given: the recording's (or --pose-file's) poses; kiss-icp: LiDAR "
                        "odometry from the scans (recordings without poses)")
    g.add_argument("--pose-file", help="poses to use instead of the recording's (KITTI or TUM form)")
    g.add_argument("--depth-intrinsics", help="fx,fy,cx,cy of the depth camera (7scenes, tum-rgbd)")
    g.add_argument("--camera", help="colour camera MODEL:p1,p2,... (COLMAP order)")
    g.add_argument("--depth-time-offset", type=float, metavar="SECONDS",
                   help="place each depth image on the trajectory at its own time stamp plus "
                        "this (default: at its colour image's pose; docs/MAPPING.md, 'Depth "
                        "time stamps')")
    g.add_argument("--calibration", choices=("auto", "on", "off"), default="auto",
                   help="refine the database camera (intrinsics, distortion) and its extrinsic "
                        "against the map: auto (default, depth/LiDAR recordings) keeps it when "
                        "held-out images' reprojection error falls >= 10 %%; on: always; off")
    g.add_argument("--refine-calibration", dest="calibration", action="store_const", const="on",
                   help="same as --calibration on")
    g.add_argument("--no-pose-check", action="store_true",
                   help="skip registering database frames' range data against their neighbours "
                        "(the map's pose noise, which the engine adds to its covariance)")
    g = p.add_argument_group("points")
    g.add_argument("--voxel", type=float, help="voxel size in metres (default 0.05 LiDAR, 0.02 depth)")
    g.add_argument("--raw", action="store_true", help="keep raw points (no voxel downsampling)")
    g.add_argument("--min-range", type=float, default=0.0, help="drop range data nearer (m)")
    g.add_argument("--max-range", type=float, help="drop range data farther (m)")
    g.add_argument("--outliers", action="store_true", help="statistical outlier removal (open3d)")
    g.add_argument("--keep-moving", action="store_true",
                   help="LiDAR: keep points on things that moved during the recording (by default "
                        "they are removed by free-space carving along the rays)")
    g.add_argument("--flying-threshold", type=float, default=0.01,
                   help="depth: drop pixels differing from a neighbour by more than this fraction")
    g.add_argument("--no-flying-filter", action="store_true", help="depth: keep flying pixels")
    g = p.add_argument_group("rosbag")
    g.add_argument("--cloud-topic", help="sensor_msgs/PointCloud2 topic (default: the only one)")
    g.add_argument("--image-topic", help="sensor_msgs/Image or CompressedImage topic(s), "
                                         "comma-separated for several cameras (default: the "
                                         "only one)")
    g.add_argument("--info-topic", help="sensor_msgs/CameraInfo topic(s), in the order of "
                                        "--image-topic (default: /ns/camera_info next to each "
                                        "image topic, else the one with its frame_id)")
    g.add_argument("--odom-topic", help="nav_msgs/Odometry topic for --bag-poses odom")
    g.add_argument("--bag-poses", choices=("auto", "odom", "tf", "none"), default="auto",
                   help="where the scout's poses come from: odom (--odom-topic), tf (/tf to "
                        "--world-frame), none (use --poses kiss-icp), auto (odom, else tf, "
                        "else none)")
    g.add_argument("--world-frame", help="tf pose source: the fixed frame (e.g. map, odom)")
    g.add_argument("--extrinsic", help="T_cam_lidar as x,y,z,qx,qy,qz,qw (else tf_static)")

    p = cli.command("info", cmd_info, "counts, bounds and metadata of a map", group="map",
                    group_help=GROUP_HELP)
    p.add_argument("map", help="map folder")
    p.add_argument("--json", action="store_true", help="print the map's summary as JSON")
    p.add_argument("--no-verify", action="store_true", help="skip checksum verification")

    p = cli.command("show", cmd_show, "bird's-eye view PNG of a map (or a point overlay)",
                    group="map", group_help=GROUP_HELP, extra="mapping")
    p.add_argument("--json", action="store_true", help="print {out} as JSON")
    p.add_argument("map", help="map folder")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--overlay", type=int, metavar="I",
                   help="instead: project the points co-visible with database image I onto it")
