"""Run the full Table I on a synthetic world, a 7-Scenes folder or a TUM RGB-D sequence (the
tum-fr1-rpy protocol); results go to bench/results/.

    python bench/eval_table.py --world /tmp/world-small            # -> bench/results/world-small/
    python bench/eval_table.py --7scenes ../shared/data/7scenes-redkitchen-50
    python bench/eval_table.py --tum ../shared/data/tum-fr1-rpy    # rows retrieval, ours, sift
    python bench/eval_table.py --world DIR --name office -- --max-queries 100 --engine-option num_references=2

Everything after ``--`` goes to ``cloudvision eval`` unchanged. Maps are built once into
``bench/results/<name>/maps`` and reused by later runs (``-- --rebuild`` to rebuild).
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = []
    if "--" in argv:
        k = argv.index("--")
        argv, extra = argv[:k], argv[k + 1:]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--world", type=Path)
    src.add_argument("--7scenes", dest="sevenscenes", type=Path)
    src.add_argument("--tum", type=Path)
    p.add_argument("--name", help="results subfolder (default: the source folder's name)")
    p.add_argument("--rows", default=None, help="default: retrieval,ours,sift for --tum, else "
                   "retrieval,ours,raw,sfm,sift")
    p.add_argument("--out", type=Path, default=None, help="results folder (default bench/results/NAME)")
    args = p.parse_args(argv)
    source = args.world or args.sevenscenes or args.tum
    out = args.out or HERE / "results" / (args.name or source.resolve().name)
    flag = "--world" if args.world else "--7scenes" if args.sevenscenes else "--tum"
    rows = args.rows or ("retrieval,ours,sift" if args.tum else "retrieval,ours,raw,sfm,sift")
    cmd = [sys.executable, "-m", "cloudvision_vps.cli.main", "eval", flag, str(source),
           "--rows", rows, "--out", str(out), *extra]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    rc = subprocess.call(cmd, env=env)
    out.mkdir(parents=True, exist_ok=True)
    (out / "command.txt").write_text(
        " ".join(cmd) + f"\n# rc={rc} wall={time.perf_counter() - t0:.0f}s "
        f"host={platform.node()} cpus={os.cpu_count()} python={platform.python_version()} "
        f"loadavg={' '.join(open('/proc/loadavg').read().split()[:3])}\n")
    return rc


if __name__ == "__main__":
    sys.exit(main())
