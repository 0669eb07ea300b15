"""JPEG vs PNG queries: bytes per query, encode time, and accuracy paired per query.

    python bench/jpeg_queries.py size --frames /work/shared/data/tum-fr1-rpy/rgb --n 40
    python bench/jpeg_queries.py accuracy --7scenes /work/shared/data/7scenes-redkitchen-50 \
        --out /tmp/h2/jpeg-7scenes
    python bench/jpeg_queries.py accuracy --tum /work/shared/data/tum-fr1-rpy --max-queries 60 \
        --out /tmp/h2/jpeg-tum

``size``: each frame decoded to RGB, then encoded by the SDK (``encode_png``: numpy + zlib
level 6; ``encode_jpeg``: Pillow) -> bytes and encode time (median of 3 per frame).
``accuracy``: the ``ours`` row of ``cloudvision eval`` run twice on the same map and queries,
once on the decoded pixels (what a lossless PNG query delivers) and once on those pixels after
a JPEG round trip (SDK encoder, server decoder); errors paired per query. Prints a table and
writes ``paired.json`` into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry.imagefile import decode_image, encode_jpeg, encode_png


def cmd_size(args) -> int:
    frames = sorted(Path(args.frames).glob("*.[jp][pn]g"))
    idx = np.unique(np.linspace(0, len(frames) - 1, min(args.n, len(frames))).round().astype(int))
    rows = {"png": [], "jpeg": []}
    for i in idx:
        rgb = decode_image(frames[i].read_bytes(), frames[i].name)
        for kind, enc in (("png", encode_png), ("jpeg", lambda a: encode_jpeg(a, args.quality))):
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                data = enc(rgb)
                times.append(time.perf_counter() - t0)
            rows[kind].append((len(data), min(times) * 1e3))
    out = {"frames": len(idx), "size": f"{rgb.shape[1]}x{rgb.shape[0]}", "quality": args.quality,
           "loadavg": Path("/proc/loadavg").read_text().split()[:3]}
    for kind, r in rows.items():
        out[kind] = {"median_bytes": statistics.median(b for b, _ in r),
                     "median_encode_ms": round(statistics.median(t for _, t in r), 2)}
    out["bytes_ratio_png_over_jpeg"] = round(out["png"]["median_bytes"] / out["jpeg"]["median_bytes"], 2)
    out["time_ratio_png_over_jpeg"] = round(out["png"]["median_encode_ms"] / out["jpeg"]["median_encode_ms"], 2)
    print(json.dumps(out, indent=1))
    return 0


@dataclass(frozen=True)
class JpegQuery:
    """A query whose pixels go through the SDK's JPEG encoder and the server's decoder."""

    inner: object
    quality: int

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def load_rgb(self) -> np.ndarray:
        rgb = self.inner.load_rgb()
        return decode_image(encode_jpeg(rgb, self.quality), self.inner.name, size=self.camera.size)


def cmd_accuracy(args) -> int:
    from cloudvision_vps.evaluation import maps as evmaps
    from cloudvision_vps.evaluation.queries import QuerySet
    from cloudvision_vps.evaluation.runner import EvalOptions, evaluate
    from cloudvision_vps.geometry import recall_table

    out = Path(args.out)
    maps_dir = out / "maps"
    if args.sevenscenes:
        maps, queries = evmaps.seven_scenes_maps(args.sevenscenes, maps_dir, ("lidar",), 10, {}, False)
    else:
        maps, queries = evmaps.tum_maps(args.tum, maps_dir, ("lidar",))
    queries = queries.head(args.max_queries)
    jq = QuerySet([JpegQuery(q, args.quality) for q in queries.queries], queries.source,
                  queries.format, queries.metadata)
    res = {}
    for kind, qs in (("png", queries), ("jpeg", jq)):
        (row,) = evaluate(["ours"], qs, maps, EvalOptions())
        res[kind] = {r.name: r.errors for r in row.records}
        print(f"{kind}: done", file=sys.stderr, flush=True)
    names = [q.name for q in queries.queries]
    pairs = [(n, *res["png"][n], *res["jpeg"][n]) for n in names]
    both = [p for p in pairs if np.isfinite(p[1]) and np.isfinite(p[3])]
    summary = {"queries": len(names), "quality": args.quality,
               "loadavg": Path("/proc/loadavg").read_text().split()[:3]}
    for kind, (it, ir) in (("png", (1, 2)), ("jpeg", (3, 4))):
        et = [p[it] for p in pairs]
        er = [p[ir] for p in pairs]
        summary[kind] = {
            "localized": int(sum(np.isfinite(et))),
            "median_t_cm": round(100 * float(np.median(et)), 2),
            "median_r_deg": round(float(np.median(er)), 3),
            "recall": recall_table(et, er),
        }
    dt = [100 * (p[3] - p[1]) for p in both]
    dr = [p[4] - p[2] for p in both]
    summary["paired"] = {
        "both_localized": len(both),
        "only_png": sum(np.isfinite(p[1]) and not np.isfinite(p[3]) for p in pairs),
        "only_jpeg": sum(np.isfinite(p[3]) and not np.isfinite(p[1]) for p in pairs),
        "median_delta_t_cm": round(float(np.median(dt)), 3) if dt else None,
        "median_abs_delta_t_cm": round(float(np.median(np.abs(dt))), 3) if dt else None,
        "median_delta_r_deg": round(float(np.median(dr)), 4) if dr else None,
        "jpeg_worse_t": sum(d > 0 for d in dt), "jpeg_better_t": sum(d < 0 for d in dt),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "paired.json").write_text(json.dumps(
        {"summary": summary, "per_query": [dict(zip(
            ("name", "png_t_m", "png_r_deg", "jpeg_t_m", "jpeg_r_deg"),
            [p[0], *[x if np.isfinite(x) else None for x in p[1:]]])) for p in pairs]},
        indent=1, default=str))
    print(json.dumps(summary, indent=1, default=str))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("size")
    p.add_argument("--frames", required=True)
    p.add_argument("--n", type=int, default=40)
    p.add_argument("--quality", type=int, default=90)
    p.set_defaults(func=cmd_size)
    p = sub.add_parser("accuracy")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--7scenes", dest="sevenscenes")
    src.add_argument("--tum")
    p.add_argument("--max-queries", type=int, default=None)
    p.add_argument("--quality", type=int, default=90)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_accuracy)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
