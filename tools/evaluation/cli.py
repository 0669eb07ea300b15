"""``cloudvision eval``: the paper's Table I on a map + query set, a world folder, 7-Scenes or
a TUM RGB-D sequence (the tum-fr1-rpy protocol).

    cloudvision eval --tum ../shared/data/tum-fr1-rpy --out /tmp/x/tum
    cloudvision eval --tum DIR --camera PINHOLE:525,525,319.5,239.5      # another colour camera
    cloudvision eval --map M --queries IMAGES --gt poses.txt --camera MODEL:p1,...
    cloudvision eval --7scenes DIR --negatives ../shared/data/tum-fr1-rpy  # + cross-map negatives

Imports here are light; the evaluation modules are imported inside the command function.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROW_HELP = ("retrieval = retrieval only; ours = engine on the LiDAR map; raw = engine on the "
            "raw-scan map; sfm = engine on an SfM map triangulated from the database images; "
            "sift = SIFT + PnP-RANSAC on the LiDAR map")


def register(cli) -> None:
    p = cli.command(
        "eval", _cmd_eval,
        help="Localization benchmark (the paper's Table I): medians, recalls, map size, "
             "retrieval recall@1 and latency per method; writes table.md, results.json, cdf.png",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--map", type=Path, help="LiDAR map folder (map format v1); needs --queries")
    src.add_argument("--world", type=Path, help="synthetic world folder: builds the maps from "
                     "scout/ (into --maps-dir), queries from robot/")
    src.add_argument("--7scenes", dest="sevenscenes", type=Path, metavar="DIR",
                     help="7-Scenes folder: maps from every --db-step-th frame, queries = the others")
    src.add_argument("--tum", type=Path, metavar="DIR",
                     help="TUM RGB-D folder with map_frames.txt, db_frames.txt, queries_gt.txt "
                          "(the tum-fr1-rpy protocol): map, database and queries from those "
                          "(default rows: retrieval, ours, sift)")
    p.add_argument("--raw-map", type=Path, help="raw-scan map folder for the 'raw' row (with --map)")
    p.add_argument("--queries", type=Path, help="query set, evaluated whole: a robot run folder, a "
                   "7-Scenes folder (frames that are database images of the map left out, said "
                   "so), or an image folder with --gt")
    p.add_argument("--queries-format", default="auto", choices=("auto", "robot", "7scenes"))
    p.add_argument("--gt", type=Path, metavar="FILE",
                   help="ground-truth poses of the --queries images: 'name tx ty tz qx qy qz qw' "
                        "lines, camera-to-map (TUM form; name = file name, name without extension "
                        "or rgb.txt timestamp); needs --camera")
    p.add_argument("--gt-format", default="cloudvision", choices=("cloudvision", "tum", "hloc", "kitti"),
                   help="layout of --gt (as localize --poses-format): cloudvision/tum camera-to-map "
                        "'name|timestamp tx ty tz qx qy qz qw', hloc map-to-camera 'name qw qx qy "
                        "qz tx ty tz', kitti 3x4 camera-to-map (line k = k-th image by name)")
    p.add_argument("--camera", metavar="MODEL:p1,...",
                   help="query colour camera, COLMAP model and order (--gt: required; --tum: "
                        "default TUM's published FULL_OPENCV freiburg1 calibration, e.g. "
                        "PINHOLE:525,525,319.5,239.5 for the nominal one)")
    p.add_argument("--negatives", type=Path, metavar="DIR",
                   help="images of another place (a folder, a TUM or 7-Scenes sequence): each row's "
                        "localized rate on them is reported (should be 0)")
    p.add_argument("--negatives-camera", metavar="MODEL:p1,...",
                   help="camera of --negatives (default: a robot run's camera.json, TUM freiburg1 for a TUM folder, the "
                        "7-Scenes pinhole for a 7-Scenes folder; else required)")
    p.add_argument("--max-negatives", type=int, default=50, help="negatives evaluated (evenly spread)")
    p.add_argument("--rows", default=None,
                   help=f"comma-separated rows (default: all the given maps allow). {ROW_HELP}")
    p.add_argument("--out", type=Path, default=Path("eval-results"), help="output folder")
    p.add_argument("--json", action="store_true",
                   help="print the per-row summaries and the output paths as JSON on stdout "
                        "instead of the tables (progress stays on stderr)")
    p.add_argument("--max-queries", type=int, default=None, help="evaluate at most N queries (evenly spread)")
    p.add_argument("--db-step", type=int, default=10, help="7-Scenes: database = every N-th frame")
    p.add_argument("--map-depth", default="all", choices=("all", "database"),
                   help="7-Scenes: map points from the depth of all frames, or of the database "
                        "frames only")
    p.add_argument("--maps-dir", type=Path, default=None, help="where built maps go (default OUT/maps)")
    p.add_argument("--rebuild", action="store_true", help="rebuild maps even if --maps-dir has them")
    p.add_argument("--retriever", default="auto", choices=("auto", "engine", "onnx", "thumbnail"),
                   help="global descriptor of the retrieval and SIFT rows (auto: the engine's)")
    p.add_argument("--engine-option", action="append", default=[], metavar="KEY=VALUE",
                   help="EngineConfig override (value parsed as JSON when it can be); repeatable")
    p.add_argument("--build-option", action="append", default=[], metavar="KEY=VALUE",
                   help="BuildOptions override for built maps; repeatable")
    p.add_argument("--sift-option", action="append", default=[], metavar="KEY=VALUE",
                   help="SiftPnPConfig override; repeatable")
    p.add_argument("--sfm-option", action="append", default=[], metavar="KEY=VALUE",
                   help="SfmConfig override; repeatable")
    p.add_argument("--variant", action="append", default=[], metavar="NAME:ROW.KEY=VALUE,...",
                   help="A/B in the same run: the rows named (ours/raw/sfm: EngineConfig keys, "
                        "sift: SiftPnPConfig keys) again with these options, right after the base "
                        "row, keyed ROW@NAME, compared per query in the table; repeatable. E.g. "
                        "nopool:ours.pnp_pool_size=1 or opencv:sift.pnp_method=magsac")


def parse_options(items: list[str], what: str) -> dict:
    """["a=1", "b=x"] -> {"a": 1, "b": "x"} (JSON values when they parse)."""
    from cloudvision_vps.errors import UsageError as CommandError  # exit code 2

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise CommandError(f"{what} must be KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def _cmd_eval(args: argparse.Namespace) -> int:
    # bad arguments and unreadable inputs: UsageError (exit 2); failures while evaluating: 1
    from cloudvision_vps.errors import CommandError, UsageError

    from .queries import QuerySetError
    from .runner import ROWS, EvalOptions, evaluate, parse_rows, parse_variant

    try:
        variants = dict(parse_variant(v) for v in args.variant)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    opts = EvalOptions(
        variants=variants,
        retriever=args.retriever,
        engine_options=parse_options(args.engine_option, "--engine-option"),
        sift=parse_options(args.sift_option, "--sift-option"),
        sfm=parse_options(args.sfm_option, "--sfm-option"),
    )
    build_opts = parse_options(args.build_option, "--build-option")
    _one_blas_thread()
    try:
        requested = parse_rows(args.rows) if args.rows else None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    maps_dir = args.maps_dir or args.out / "maps"
    try:
        maps, queries, source = _load(args, requested, maps_dir, build_opts)
    except (QuerySetError, FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    default_rows = ["retrieval", "ours", "sift"] if args.tum else list(ROWS)
    keys = requested or [k for k in default_rows if maps.get(ROWS[k]) is not None]
    missing = [k for k in keys if maps.get(ROWS[k]) is None]
    if missing:
        raise UsageError(f"row(s) {missing} need a raw-scan map: give --raw-map (or use --world/--7scenes)")
    queries = queries.head(args.max_queries)
    try:
        negatives = _negatives(args)
    except (QuerySetError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    left_out = queries.metadata.get("excluded_database_frames")
    if left_out:
        print(f"{len(left_out)} frames of {queries.source} are database images of the map: not "
              f"queries ({', '.join(left_out[:3])}{', ...' if len(left_out) > 3 else ''})",
              file=sys.stderr)
    print(f"evaluating {len(queries)} queries ({queries.format}, {queries.source}); rows: {', '.join(keys)}"
          + (f"; {len(negatives)} negatives ({negatives.source})" if negatives else ""),
          file=sys.stderr)

    def progress(key: str, i: int, n: int) -> None:
        if i == n or i % max(1, n // 10) == 0:
            print(f"  {key}: {i}/{n}", file=sys.stderr, flush=True)

    try:
        rows = evaluate(keys, queries, maps, opts, progress, negatives=negatives)
    except (ValueError, LookupError) as exc:
        raise CommandError(str(exc)) from None
    from .results import markdown_table, write_outputs

    meta = {
        "source": source, "queries": queries.source, "query_format": queries.format,
        "num_queries": len(queries), "query_metadata": queries.metadata, "rows": keys,
        "retriever": args.retriever, "camera": args.camera,
        "negatives": None if negatives is None else {"source": negatives.source, "n": len(negatives)},
        "engine_options": opts.engine_options, "sift_options": opts.sift, "sfm_options": opts.sfm,
        "build_options": build_opts, "variants": variants,
        "maps": {k: {"points": m.num_points, "images": m.num_images, "source": m.metadata.get("source")}
                 for k, m in maps.items() if m is not None},
    }
    paths = write_outputs(rows, args.out, meta)
    if args.json:  # the per-row summaries and the output files; per-query records stay in the file
        doc = json.loads(Path(paths["json"]).read_text())
        print(json.dumps({"outputs": {k: str(v) for k, v in paths.items()},
                          "rows": [{k: r[k] for k in ("key", "label", "map_points", "summary")
                                    if k in r} for r in doc["rows"]]}, indent=1))
        return 0
    print()
    print(markdown_table(rows))
    print()
    from .results import detail_table, paired_table, trust_table

    print(detail_table(rows))
    print()
    print(trust_table(rows))
    if any("variant_of" in r.metadata for r in rows):
        print()
        print(paired_table(rows))
    print()
    print(f"wrote {paths['table']}, {paths['json']}, {paths['plot']}")
    return 0


def _one_blas_thread() -> None:
    """Every row of the run on one BLAS thread, as the engine runs (``limit_blas_threads``,
    set when it loads): the rows' latencies compare under the same threads whichever row
    loads the engine first (docs/PERFORMANCE.md, "BLAS")."""
    try:  # its imports (threadpoolctl, cv2, faiss) are inside the call
        from cloudvision_vps.server.engine.networks import limit_blas_threads

        limit_blas_threads()
    except ImportError:  # no server extra: no engine row either
        return


def _load(args, requested, maps_dir: Path, build_opts: dict):
    from .queries import read_queries

    want_raw = requested is None or "raw" in requested
    kinds = ("lidar", "raw") if want_raw else ("lidar",)
    if args.world:
        from .maps import world_maps

        maps, queries = world_maps(args.world, maps_dir, kinds, build_opts, args.rebuild)
        return maps, queries, str(args.world)
    if args.tum:
        from .maps import TUM_FR1_CAMERA, tum_maps

        maps, queries = tum_maps(args.tum, maps_dir, kinds if requested else ("lidar",),
                                 args.camera or TUM_FR1_CAMERA, build_opts, args.rebuild)
        return maps, queries, str(args.tum)
    if args.sevenscenes:
        from .maps import seven_scenes_maps

        maps, queries = seven_scenes_maps(args.sevenscenes, maps_dir, kinds, args.db_step,
                                          build_opts, args.rebuild, map_depth=args.map_depth)
        return maps, queries, str(args.sevenscenes)
    from cloudvision_vps.errors import UsageError as CommandError  # arguments, inputs: exit 2
    from cloudvision_vps.mapstore.format import MapFormatError, read_map

    if args.queries is None:
        raise CommandError("--map needs --queries")
    try:
        maps = {"lidar": read_map(args.map), "raw": read_map(args.raw_map) if args.raw_map else None}
    except MapFormatError as exc:
        raise CommandError(f"cannot read the map: {exc}") from None
    if args.gt is not None:
        from .queries import read_pose_file_queries

        if not args.camera:
            raise CommandError("--gt needs --camera MODEL:p1,... (the query camera)")
        return maps, read_pose_file_queries(args.queries, args.gt, _camera(args.camera, args.queries),
                                            "poses", args.gt_format), str(args.map)
    kw = {}
    fmt = args.queries_format
    if fmt in ("7scenes", "auto"):
        # an explicit query set is evaluated whole (no --db-step split of it)
        kw = {"step": None, "exclude_names": {im.name for im in maps["lidar"].images}}
    queries = read_queries(args.queries, fmt, **kw)
    return maps, queries, str(args.map)


def _first_image(folder: Path) -> Path:
    from .queries import IMAGE_EXTS, QuerySetError, _tum_rgb_list

    tum = _tum_rgb_list(folder)
    if tum:
        return next(iter(tum.values()))
    root = folder / "rgb" if (folder / "rgb").is_dir() else folder
    for p in sorted(root.iterdir()) if root.is_dir() else []:
        if p.suffix.lower() in IMAGE_EXTS:
            return p
    raise QuerySetError(folder, "no images (.png / .jpg)")


def _camera(spec: str, folder: Path):
    """A camera spec with the size of the folder's first image."""
    from cloudvision_vps.mapstore.readers import RecordingError
    from cloudvision_vps.mapstore.readers.common import image_size, parse_camera_spec

    try:
        return parse_camera_spec(spec, *image_size(_first_image(folder)), "--camera")
    except RecordingError as exc:
        raise ValueError(str(exc)) from None


def _negatives(args):
    """The --negatives set (None without one)."""
    if args.negatives is None:
        return None
    from .maps import TUM_FR1_CAMERA
    from .queries import SEVEN_SCENES_COLOR, read_negatives

    spec = args.negatives_camera
    robot = args.negatives / "camera.json"
    if spec is None and robot.is_file():  # a robot run (or a world's robot/): its own camera
        from .queries import read_robot_negatives

        return read_robot_negatives(args.negatives, args.max_negatives)
    if spec is None:
        if (args.negatives / "rgb.txt").is_file():
            spec = TUM_FR1_CAMERA
        elif any(args.negatives.glob("frame-*.color.*")):
            spec = "PINHOLE:" + ",".join(str(x) for x in SEVEN_SCENES_COLOR)
        else:
            raise ValueError(f"--negatives {args.negatives}: neither a TUM nor a 7-Scenes folder; "
                             "give --negatives-camera MODEL:p1,...")
    return read_negatives(args.negatives, _camera(spec, args.negatives), args.max_negatives)
