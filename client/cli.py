"""Client commands of ``cloudvision``: ``map upload|list|get|delete``, ``job wait``, ``localize``.

The server URL and API key come from ``--server``/``--api-key`` or the environment
(``CLOUDVISION_URL``, ``CLOUDVISION_API_KEY``). Light imports only (numpy, httpx, tqdm).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict
from pathlib import Path

from cloudvision_vps.errors import CommandError
from cloudvision_vps.geometry import PARAM_NAMES, Camera

from . import errors
from .clients import Client
from .imaging import DEFAULT_JPEG_QUALITY, IMAGE_FORMATS
from .posesfile import format_pose_line

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def make_client(args: argparse.Namespace) -> Client:
    """The SDK client from ``--server``/``--api-key`` (or the environment)."""
    if getattr(args, "verbose", 0) < 2:  # httpx logs every request at INFO: noise here
        logging.getLogger("httpx").setLevel(logging.WARNING)
    try:
        return Client(args.server, args.api_key)
    except ValueError as exc:
        raise CommandError(f"{exc} (or pass --server / --api-key)") from None


def _connection_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", default=None, help="server URL; env CLOUDVISION_URL if omitted")
    p.add_argument("--api-key", default=None, help="API key; env CLOUDVISION_API_KEY if omitted")


def parse_camera_spec(spec: str, width: int, height: int) -> Camera:
    """``MODEL:p1,p2,...`` (COLMAP model and parameter order) -> Camera of that size."""
    model, sep, rest = spec.partition(":")
    model = model.strip().upper()
    if not sep or model not in PARAM_NAMES:
        raise CommandError(
            f"--camera {spec!r}: expected MODEL:p1,p2,... with MODEL one of {sorted(PARAM_NAMES)}"
        )
    try:
        params = [float(x) for x in rest.split(",") if x.strip()]
        return Camera(model, width, height, params)
    except ValueError as exc:
        raise CommandError(f"--camera {spec!r}: {exc}") from None


def _collect_images(paths: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise CommandError(f"{p}: no .png or .jpg images in this folder")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise CommandError(f"{p}: no such image file or folder")
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise CommandError("image file names must be unique (they name the lines of --out)")
    return out


def _image_size(path: Path) -> tuple[int, int]:
    from cloudvision_vps.geometry.imagefile import image_size  # header sniffing, no decoding

    return image_size(path.read_bytes())  # ValueError: not a PNG/JPEG or a damaged header


def _api_call(func, *a, **kw):
    """Run an SDK call, turning SDK errors into one-line user errors."""
    try:
        return func(*a, **kw)
    except (errors.CloudVisionError, ValueError, OSError) as exc:
        raise CommandError(str(exc)) from None


# --------------------------------------------------------------------------- commands
def cmd_map_upload(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    with make_client(args) as client, tqdm(total=0, unit="B", unit_scale=True,
                                           desc="upload", disable=args.quiet) as bar:
        def progress(sent: int, total: int) -> None:
            bar.total = total
            bar.update(sent - bar.n)

        job = _api_call(client.upload_map, args.map, name=args.name, progress=progress)
        bar.close()
        print(f"map {job.map_id}: ingest job {job.job_id} {job.state}")
        if args.wait:
            job = _wait(client, job.job_id, args.timeout, args.quiet)
            print(f"map {job.map_id} ready")
    return 0


def _wait(client: Client, job_id: str, timeout: float, quiet: bool = False):
    from tqdm import tqdm

    with tqdm(total=100, desc="ingest", unit="%", disable=quiet) as bar:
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
        print(json.dumps([asdict(m) for m in maps], indent=2, default=str))
        return 0
    w = max([len(m.map_id) for m in maps] + [6])
    print(f"{'MAP_ID':<{w}}  {'STATE':<10} {'POINTS':>9} {'IMAGES':>7}  NAME")
    for m in maps:
        print(f"{m.map_id:<{w}}  {m.state:<10} {m.num_points:>9} {m.num_images:>7}  {m.name}")
    return 0


def cmd_map_get(args: argparse.Namespace) -> int:
    with make_client(args) as client:
        info = _api_call(client.get_map, args.map_id)
    print(json.dumps(asdict(info), indent=2, default=str))
    return 0


def cmd_map_delete(args: argparse.Namespace) -> int:
    with make_client(args) as client:
        _api_call(client.delete_map, args.map_id)
    print(f"deleted map {args.map_id}")
    return 0


def cmd_job_wait(args: argparse.Namespace) -> int:
    with make_client(args) as client:
        job = _wait(client, args.job_id, args.timeout, args.quiet)
    print(f"job {job.job_id}: {job.state} (map {job.map_id})")
    return 0


def cmd_localize(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    images = _collect_images(args.images)
    if (args.width is None) != (args.height is None):
        raise CommandError("give both --width and --height, or neither")
    parse_camera_spec(args.camera, 1, 1)  # a bad --camera fails before any request
    lines, failures = [], []
    with make_client(args) as client:
        for path in tqdm(images, desc="localize", unit="img", disable=args.quiet):
            try:
                w, h = (args.width, args.height) if args.width else _image_size(path)
                camera = parse_camera_spec(args.camera, w, h)
                r = client.localize(args.map, path, camera, top_k=args.top_k,
                                    image_format=args.image_format,
                                    jpeg_quality=args.jpeg_quality)
            except (errors.InvalidInputError, errors.PayloadTooLargeError, ValueError) as exc:
                failures.append((path.name, str(exc)))  # this image is bad; go on
                continue
            except errors.CloudVisionError as exc:
                raise CommandError(f"{path.name}: {exc}") from None
            if r.localized:
                lines.append(format_pose_line(path.name, r.T_map_cam))
            else:
                failures.append((path.name, r.message or r.status))
    Path(args.out).write_text("".join(line + "\n" for line in lines))
    print(f"localized {len(lines)}/{len(images)} images -> {args.out}")
    if failures:
        print(f"not localized ({len(failures)}):", file=sys.stderr)
        for name, why in failures:
            print(f"  {name}: {why}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- registration
def register(cli) -> None:
    group = dict(group="map", group_help="build, upload and manage maps")
    p = cli.command("upload", cmd_map_upload, "upload a map folder or archive to a server", **group)
    p.add_argument("map", help="map folder (packed first) or map archive")
    p.add_argument("--name", default=None, help="display name (default: the folder name)")
    p.add_argument("--wait", action="store_true", help="wait until the map is ready")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to --wait at most")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    _connection_args(p)

    p = cli.command("list", cmd_map_list, "list the maps on a server", **group)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    _connection_args(p)

    p = cli.command("get", cmd_map_get, "show one map (JSON)", **group)
    p.add_argument("map_id")
    _connection_args(p)

    p = cli.command("delete", cmd_map_delete, "delete a map (admin key)", **group)
    p.add_argument("map_id")
    _connection_args(p)

    p = cli.command("wait", cmd_job_wait, "wait for an ingest job to finish",
                    group="job", group_help="follow server jobs")
    p.add_argument("job_id")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds to wait at most")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    _connection_args(p)

    p = cli.command("localize", cmd_localize,
                    "localize images in a map; writes 'name tx ty tz qx qy qz qw' "
                    "(camera-to-map) per localized image")
    p.add_argument("images", nargs="+", help="PNG/JPEG files, or folders of them")
    p.add_argument("--map", required=True, help="map id")
    p.add_argument("--camera", required=True,
                   help="MODEL:p1,p2,... in COLMAP order, e.g. PINHOLE:525,525,319.5,239.5")
    p.add_argument("--width", type=int, default=None, help="image width (default: from the file)")
    p.add_argument("--height", type=int, default=None, help="image height (default: from the file)")
    p.add_argument("--out", required=True, help="output poses file")
    p.add_argument("--top-k", type=int, default=None, help="retrieved references to try")
    p.add_argument("--image-format", choices=IMAGE_FORMATS, default="jpeg",
                   help="jpeg: PNG files are sent as JPEG of --jpeg-quality (about 7x smaller), "
                        "JPEG files as they are; png: every file as it is (lossless)")
    p.add_argument("--jpeg-quality", type=int, default=DEFAULT_JPEG_QUALITY, metavar="Q",
                   help="JPEG quality 1..100")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    _connection_args(p)
