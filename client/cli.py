"""Client commands of ``cloudvision``: ``map upload|list|get|delete``, ``job wait``, ``localize``.

The server URL and API key come from ``--server``/``--api-key`` or the environment
(``CLOUDVISION_URL``, ``CLOUDVISION_API_KEY``). Light imports only (numpy, httpx, tqdm).
``args.progress``, ``args.quiet`` and the exit codes are the CLI's (cloudvision_vps.cli.main).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from cloudvision_vps.errors import CommandError, UsageError
from cloudvision_vps.geometry import PARAM_NAMES, Camera

from . import errors
from .clients import Client
from .imaging import DEFAULT_JPEG_QUALITY, IMAGE_FORMATS
from .posesfile import POSE_FORMATS, format_pose_line

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def make_client(args: argparse.Namespace) -> Client:
    """The SDK client from ``--server``/``--api-key`` (or the environment)."""
    try:
        return Client(args.server, args.api_key)
    except ValueError as exc:
        raise UsageError(f"{exc} (or pass --server / --api-key)") from None


def _connection_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("server")
    g.add_argument("--server", default=None, help="server URL (default: env CLOUDVISION_URL)")
    g.add_argument("--api-key", default=None, help="API key (default: env CLOUDVISION_API_KEY)")


def _json_flag(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as JSON on stdout")


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=str))


def parse_camera_spec(spec: str, width: int, height: int) -> Camera:
    """``MODEL:p1,p2,...`` (COLMAP model and parameter order) -> Camera of that size."""
    model, sep, rest = spec.partition(":")
    model = model.strip().upper()
    if not sep or model not in PARAM_NAMES:
        raise UsageError(
            f"--camera {spec!r}: expected MODEL:p1,p2,... with MODEL one of {sorted(PARAM_NAMES)}"
        )
    try:
        params = [float(x) for x in rest.split(",") if x.strip()]
        return Camera(model, width, height, params)
    except ValueError as exc:
        raise UsageError(f"--camera {spec!r}: {exc}") from None


def _collect_images(paths: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise UsageError(f"{p}: no .png or .jpg images in this folder")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise UsageError(f"{p}: no such image file or folder")
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise UsageError("image file names must be unique (they name the output lines)")
    return out


def _image_size(path: Path) -> tuple[int, int]:
    from cloudvision_vps.geometry.imagefile import image_size  # header sniffing, no decoding

    return image_size(path.read_bytes())  # ValueError: not a PNG/JPEG or a damaged header


def _api_call(func, *a, **kw):
    """Run an SDK call, turning SDK errors into one-line runtime errors (exit code 1)."""
    try:
        return func(*a, **kw)
    except (errors.CloudVisionError, ValueError, OSError) as exc:
        raise CommandError(str(exc)) from None


def _progress_bar(args, **kw):
    from tqdm import tqdm

    return tqdm(disable=not args.progress, **kw)


# --------------------------------------------------------------------------- commands
def cmd_map_upload(args: argparse.Namespace) -> int:
    with make_client(args) as client, _progress_bar(args, total=0, unit="B", unit_scale=True,
                                                    desc="upload") as bar:
        def progress(sent: int, total: int) -> None:
            bar.total = total
            bar.update(sent - bar.n)

        job = _api_call(client.upload_map, args.map, name=args.name, progress=progress)
        bar.close()
        if args.wait:
            job = _wait(client, job.job_id, args.timeout, args)
    if args.json:
        _print_json(asdict(job))
    elif args.quiet:
        print(job.map_id)  # just the id, for scripts: MAP_ID=$(cloudvision map upload -q ...)
    else:
        print(f"map {job.map_id}: ingest job {job.job_id} {job.state}"
              + (" (map ready)" if args.wait else ""))
    return 0


def _wait(client: Client, job_id: str, timeout: float, args):
    with _progress_bar(args, total=100, desc="ingest", unit="%") as bar:
        def update(job) -> None:
            bar.set_postfix_str(job.state)
            bar.update(round(job.progress * 100) - bar.n)

        try:
            return client.wait_for_job(job_id, timeout=timeout, poll=1.0, on_update=update)
        except errors.CloudVisionError as exc:  # failed, timed out, or no answer
            raise CommandError(str(exc)) from None


def cmd_map_list(args: argparse.Namespace) -> int:
    with make_client(args) as client:
        maps = _api_call(client.list_maps)
    if args.json:
        _print_json([asdict(m) for m in maps])
        return 0
    w = max([len(m.map_id) for m in maps] + [6])
    print(f"{'MAP_ID':<{w}}  {'STATE':<10} {'POINTS':>9} {'IMAGES':>7}  NAME")
    for m in maps:
        print(f"{m.map_id:<{w}}  {m.state:<10} {m.num_points:>9} {m.num_images:>7}  {m.name}")
    return 0


def cmd_map_get(args: argparse.Namespace) -> int:
    with make_client(args) as client:
        info = _api_call(client.get_map, args.map_id)
    _print_json(asdict(info))
    return 0


def cmd_map_delete(args: argparse.Namespace) -> int:
    with make_client(args) as client:
        _api_call(client.delete_map, args.map_id)
    if args.json:
        _print_json({"map_id": args.map_id, "deleted": True})
    elif not args.quiet:
        print(f"deleted map {args.map_id}")
    return 0


def cmd_job_wait(args: argparse.Namespace) -> int:
    with make_client(args) as client:
        job = _wait(client, args.job_id, args.timeout, args)
    if args.json:
        _print_json(asdict(job))
    else:
        print(f"job {job.job_id}: {job.state} (map {job.map_id})")
    return 0


# --------------------------------------------------------------------------- localize
def _read_timestamps(path: str) -> dict[str, float]:
    """``timestamp file`` lines (TUM's rgb.txt) -> {file name: seconds}."""
    out = {}
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise UsageError(f"--timestamps {path}: {exc.strerror or exc}") from None
    for i, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        try:
            out[Path(parts[1]).name] = float(parts[0])
        except (IndexError, ValueError):
            raise UsageError(f"--timestamps {path}:{i}: expected 'timestamp file'") from None
    return out


def _timestamp_of(path: Path, table: dict[str, float] | None) -> float | None:
    if table is not None:
        return table.get(path.name)
    try:
        return float(path.stem)  # TUM / ROS-export names: 1305031102.175304.png
    except ValueError:
        return None


def _camera_source(args):
    """-> a function (image path) -> Camera; usage errors raised before any request."""
    if args.camera_file:
        from .camerafile import read_camera_file

        if args.width or args.height:
            raise UsageError("--width/--height go with --camera; a camera file has its size")
        try:
            cam = read_camera_file(args.camera_file, rectified=args.rectified,
                                   camera_id=args.camera_id)
        except ValueError as exc:
            raise UsageError(f"--camera-file {exc}") from None
        return lambda path: cam
    if args.rectified or args.camera_id is not None:
        raise UsageError("--rectified and --camera-id go with --camera-file")
    if (args.width is None) != (args.height is None):
        raise UsageError("give both --width and --height, or neither")
    parse_camera_spec(args.camera, 1, 1)  # a bad --camera fails before any request

    def from_spec(path: Path) -> Camera:
        w, h = (args.width, args.height) if args.width else _image_size(path)
        return parse_camera_spec(args.camera, w, h)
    return from_spec


def cmd_localize(args: argparse.Namespace) -> int:
    images = _collect_images(args.images)
    if not (args.out or args.results or args.json):
        raise UsageError("nothing to write: give --out (poses), --results (JSON lines) or --json")
    if not 1 <= args.jpeg_quality <= 100:
        raise UsageError(f"--jpeg-quality must be in 1..100, got {args.jpeg_quality}")
    camera_of = _camera_source(args)
    stamps = _read_timestamps(args.timestamps) if args.timestamps else None
    if args.poses_format == "tum" and args.out:
        missing = [p.name for p in images if _timestamp_of(p, stamps) is None]
        if missing:
            raise UsageError(f"--poses-format tum needs a time stamp per image: {missing[:3]} "
                             "have none (name files by their time stamp or give --timestamps)")
    lines, records, n_ok = [], [], 0
    with make_client(args) as client:
        for path in _progress_bar(args, iterable=images, desc="localize", unit="img"):
            ts = _timestamp_of(path, stamps)
            rec = {"name": path.name}
            try:
                camera = camera_of(path)
                r = client.localize(args.map, path, camera, top_k=args.top_k, timestamp=ts,
                                    image_format=args.image_format,
                                    jpeg_quality=args.jpeg_quality)
            except (errors.InvalidInputError, errors.PayloadTooLargeError, ValueError) as exc:
                rec.update(status="invalid_input", message=str(exc))  # this image is bad; go on
            except errors.CloudVisionError as exc:
                raise CommandError(f"{path.name}: {exc}") from None
            else:
                rec.update(r.to_dict())
                rec["name"] = path.name
                if r.localized:
                    n_ok += 1
                    key = ts if args.poses_format == "tum" else path.name
                    lines.append(format_pose_line(key, r.T_map_cam, args.poses_format))
            records.append(rec)
            if args.json:
                print(json.dumps(rec), flush=True)
    if args.out:
        Path(args.out).write_text("".join(line + "\n" for line in lines))
    if args.results:
        Path(args.results).write_text("".join(json.dumps(r) + "\n" for r in records))
    failures = [r for r in records if r["status"] != "localized"]
    if not args.quiet:
        where = ", ".join(str(p) for p in (args.out, args.results) if p)
        print(f"localized {n_ok}/{len(images)} images" + (f" -> {where}" if where else ""),
              file=sys.stderr if args.json else sys.stdout)
    if failures and not args.quiet:
        print(f"not localized ({len(failures)}):", file=sys.stderr)
        for r in failures:
            print(f"  {r['name']}: {r.get('message') or r['status']}", file=sys.stderr)
    if n_ok == 0:
        raise CommandError(f"no image localized (of {len(images)})")
    return 0


# --------------------------------------------------------------------------- registration
def register(cli) -> None:
    group = dict(group="map", group_help="build, upload and manage maps")
    p = cli.command("upload", cmd_map_upload, "upload a map folder or archive to a server; "
                    "prints the map id (alone with -q, as JSON with --json)", **group)
    p.add_argument("map", help="map folder (packed first) or map archive")
    p.add_argument("--name", default=None, help="display name (default: the folder name)")
    p.add_argument("--wait", action="store_true", help="wait until the map is ready")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to --wait at most")
    _json_flag(p, "the ingest job")
    _connection_args(p)

    p = cli.command("list", cmd_map_list, "list the maps on a server", **group)
    _json_flag(p, "the maps (instead of a table)")
    _connection_args(p)

    p = cli.command("get", cmd_map_get, "show one map (always JSON)", **group)
    p.add_argument("map_id")
    _json_flag(p, "the map (the default; accepted for uniformity)")
    _connection_args(p)

    p = cli.command("delete", cmd_map_delete, "delete a map (admin key)", **group)
    p.add_argument("map_id")
    _json_flag(p, "{map_id, deleted}")
    _connection_args(p)

    p = cli.command("wait", cmd_job_wait, "wait for an ingest job to finish",
                    group="job", group_help="follow server jobs")
    p.add_argument("job_id")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait at most")
    _json_flag(p, "the final job")
    _connection_args(p)

    p = cli.command(
        "localize", cmd_localize,
        "localize images in a map; writes the poses of the localized images (--out, "
        "--poses-format) and/or one JSON line per image with status, confidence and "
        "covariance (--results, --json); exits 1 when no image localized")
    p.add_argument("images", nargs="+", help="PNG/JPEG files, or folders of them")
    p.add_argument("--map", required=True, help="map id")
    g = p.add_argument_group("camera (one of --camera, --camera-file)").add_mutually_exclusive_group(
        required=True)
    g.add_argument("--camera", metavar="MODEL:P1,P2,...",
                   help="intrinsics in COLMAP model and order, pixel centres at integers "
                        "(OpenCV/ROS), e.g. PINHOLE:525,525,319.5,239.5; the size is read from "
                        "each image unless --width/--height")
    g.add_argument("--camera-file", metavar="FILE",
                   help="camera.json ({model, width, height, params}: the world's "
                        "robot/camera.json), a ROS CameraInfo YAML (calibration file or topic "
                        "echo) or a COLMAP cameras.txt (principal point shifted by -0.5 px)")
    p.add_argument("--rectified", action="store_true",
                   help="CameraInfo of an image_rect topic: use P (no distortion), not K + D")
    p.add_argument("--camera-id", type=int, default=None,
                   help="which camera of a COLMAP cameras.txt with several")
    p.add_argument("--width", type=int, default=None, help="image width, with --camera "
                   "(default: from each file's header)")
    p.add_argument("--height", type=int, default=None, help="image height, with --camera")
    g = p.add_argument_group("output")
    g.add_argument("--out", default=None, metavar="FILE", help="poses of the localized images")
    g.add_argument("--poses-format", choices=POSE_FORMATS, default="cloudvision",
                   help="cloudvision: 'name tx ty tz qx qy qz qw' camera-to-map; tum: "
                        "'timestamp tx ty tz qx qy qz qw' camera-to-map (evo); hloc: "
                        "'name qw qx qy qz tx ty tz' map-to-camera (COLMAP cam_from_world); "
                        "kitti: 3x4 camera-to-map matrix, row-major, one line per localized "
                        "image in input order. Camera frame: OpenCV optical (x right, y down, "
                        "z forward)")
    g.add_argument("--timestamps", metavar="FILE",
                   help="'timestamp file' lines (TUM rgb.txt) giving each image's time stamp "
                        "(default: the file name when it is a number, e.g. 1305031102.175304.png)")
    g.add_argument("--results", metavar="FILE",
                   help="one JSON line per image: name, status, confidence, T_map_cam, "
                        "covariance (6x6 row-major, left perturbation), references, message")
    g.add_argument("--json", action="store_true",
                   help="print the --results lines on stdout as they come (the summary goes to "
                        "stderr)")
    g = p.add_argument_group("query")
    g.add_argument("--top-k", type=int, default=None,
                   help="retrieved references to try (default: the server's)")
    g.add_argument("--image-format", choices=IMAGE_FORMATS, default="jpeg",
                   help="jpeg: PNG files are sent as JPEG of --jpeg-quality (about 9x smaller "
                        "at 640x480), JPEG files as they are; png: every file as it is")
    g.add_argument("--jpeg-quality", type=int, default=DEFAULT_JPEG_QUALITY, metavar="Q",
                   help="JPEG quality 1..100")
    _connection_args(p)
