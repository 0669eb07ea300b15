"""``cloudvision demo``: world -> map -> real server -> SDK upload -> localize -> accuracy table.

Light at import; the demo's steps import what they need (cloudvision_vps.demo).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def cmd_demo(args: argparse.Namespace) -> int:
    from cloudvision_vps.errors import CommandError, UsageError
    from cloudvision_vps.client import CloudVisionError
    from cloudvision_vps.demo import DemoOptions, format_table, run_demo

    if args.max_queries is not None and args.max_queries < 1:
        raise UsageError(f"--max-queries must be >= 1, got {args.max_queries}")
    opt = DemoOptions(workdir=Path(args.workdir), max_queries=args.max_queries,
                      keep_server=args.keep_server, progress=args.progress)
    t0 = time.perf_counter()
    try:
        doc = run_demo(opt, say=lambda line: None if args.json or args.quiet else print(line, flush=True))
    except (CloudVisionError, RuntimeError, OSError, ValueError) as exc:
        raise CommandError(f"demo failed: {exc}") from None
    if args.json:
        print(json.dumps({"summary": doc["summary"], "results": str(Path(args.workdir) / "results.json"),
                          "poses": str(doc["poses"]), "plot": str(doc["plot"]),
                          "time_s": round(time.perf_counter() - t0, 1)}, indent=2, default=str))
        return 0
    print()
    print("CloudVision demo: robot run localized in the map built from the scout run")
    print(format_table(doc["summary"]))
    print()
    print(f"results: {Path(args.workdir) / 'results.json'}")
    print(f"poses:   {doc['poses']}")
    print(f"plot:    {doc['plot']}")
    print(f"time:    {time.perf_counter() - t0:.1f} s")
    return 0


def register(cli) -> None:
    p = cli.command("demo", cmd_demo, "run the whole product locally on the synthetic world",
                    extra="server")
    p.add_argument("--workdir", default="runs/demo", help="where the world, map and results go")
    p.add_argument("--max-queries", type=int, default=None,
                   help="localize only this many robot images (evenly spaced; default all)")
    p.add_argument("--keep-server", action="store_true",
                   help="leave the server running afterwards (prints its URL and admin key)")
    p.add_argument("--json", action="store_true", help="print the summary and output paths as JSON")
