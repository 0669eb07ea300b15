"""``cloudvision eval``: the paper's Table I on a map + query set, a world folder or 7-Scenes.

Imports here are light; the evaluation modules are imported inside the command function.
"""
from __future__ import annotations

import argparse
import json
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
    p.add_argument("--raw-map", type=Path, help="raw-scan map folder for the 'raw' row (with --map)")
    p.add_argument("--queries", type=Path, help="query set: a robot run folder or a 7-Scenes folder")
    p.add_argument("--queries-format", default="auto", choices=("auto", "robot", "7scenes"))
    p.add_argument("--rows", default=None,
                   help=f"comma-separated rows (default: all the given maps allow). {ROW_HELP}")
    p.add_argument("--out", type=Path, default=Path("eval-results"), help="output folder")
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


def parse_options(items: list[str], what: str) -> dict:
    """["a=1", "b=x"] -> {"a": 1, "b": "x"} (JSON values when they parse)."""
    from cloudvision_vps.errors import CommandError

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
    from cloudvision_vps.errors import CommandError

    from .queries import QuerySetError
    from .runner import ROWS, EvalOptions, evaluate, parse_rows

    opts = EvalOptions(
        retriever=args.retriever,
        engine_options=parse_options(args.engine_option, "--engine-option"),
        sift=parse_options(args.sift_option, "--sift-option"),
        sfm=parse_options(args.sfm_option, "--sfm-option"),
    )
    build_opts = parse_options(args.build_option, "--build-option")
    try:
        requested = parse_rows(args.rows) if args.rows else None
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    maps_dir = args.maps_dir or args.out / "maps"
    try:
        maps, queries, source = _load(args, requested, maps_dir, build_opts)
    except (QuerySetError, FileNotFoundError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    keys = requested or [k for k in ROWS if maps.get(ROWS[k]) is not None]
    missing = [k for k in keys if maps.get(ROWS[k]) is None]
    if missing:
        raise CommandError(f"row(s) {missing} need a raw-scan map: give --raw-map (or use --world/--7scenes)")
    queries = queries.head(args.max_queries)
    print(f"evaluating {len(queries)} queries ({queries.format}, {queries.source}); rows: {', '.join(keys)}")

    def progress(key: str, i: int, n: int) -> None:
        if i == n or i % max(1, n // 10) == 0:
            print(f"  {key}: {i}/{n}", flush=True)

    try:
        rows = evaluate(keys, queries, maps, opts, progress)
    except (ValueError, LookupError) as exc:
        raise CommandError(str(exc)) from None
    from .results import markdown_table, write_outputs

    meta = {
        "source": source, "queries": queries.source, "query_format": queries.format,
        "num_queries": len(queries), "rows": keys, "retriever": args.retriever,
        "engine_options": opts.engine_options, "sift_options": opts.sift, "sfm_options": opts.sfm,
        "build_options": build_opts,
        "maps": {k: {"points": m.num_points, "images": m.num_images, "source": m.metadata.get("source")}
                 for k, m in maps.items() if m is not None},
    }
    paths = write_outputs(rows, args.out, meta)
    print()
    print(markdown_table(rows))
    print()
    print(f"wrote {paths['table']}, {paths['json']}, {paths['plot']}")
    return 0


def _load(args, requested, maps_dir: Path, build_opts: dict):
    from .queries import read_queries

    want_raw = requested is None or "raw" in requested
    kinds = ("lidar", "raw") if want_raw else ("lidar",)
    if args.world:
        from .maps import world_maps

        maps, queries = world_maps(args.world, maps_dir, kinds, build_opts, args.rebuild)
        return maps, queries, str(args.world)
    if args.sevenscenes:
        from .maps import seven_scenes_maps

        maps, queries = seven_scenes_maps(args.sevenscenes, maps_dir, kinds, args.db_step,
                                          build_opts, args.rebuild, map_depth=args.map_depth)
        return maps, queries, str(args.sevenscenes)
    from cloudvision_vps.errors import CommandError
    from cloudvision_vps.mapstore.format import MapFormatError, read_map

    if args.queries is None:
        raise CommandError("--map needs --queries")
    try:
        maps = {"lidar": read_map(args.map), "raw": read_map(args.raw_map) if args.raw_map else None}
    except MapFormatError as exc:
        raise CommandError(f"cannot read the map: {exc}") from None
    kw = {}
    fmt = args.queries_format
    if fmt in ("7scenes", "auto"):
        kw = {"step": args.db_step, "exclude_names": {im.name for im in maps["lidar"].images}}
    queries = read_queries(args.queries, fmt, **kw)
    return maps, queries, str(args.map)
