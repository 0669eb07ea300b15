"""Co-visibility speed of the map builder: N images x 1M random points (issue #4's 300-image
figure), printed as a table and written as JSON. Moved out of the test suite: a speed on a
shared machine is a measurement, not a test (ratios to a baseline belong beside it).

    python bench/covis_speed.py [--images 20] [--points 1000000] [--out covis_speed.json]
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.mapstore.build.covis import covisibility


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--images", type=int, default=20)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--out", default=None, help="JSON file (default: print only)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-50, 50, (args.points, 3)).astype(np.float32)
    pts[:, 2] *= 0.05
    cam = Camera.pinhole(640, 480, 500, 500, 319.5, 239.5)
    R = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float).T
    poses = [Pose.from_Rt(R, [0.5 * i, 0, 1]) for i in range(args.images)]
    c0, t0 = time.process_time(), time.perf_counter()
    covisibility(pts, [cam] * args.images, poses, max_range=60)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    doc = {"images": args.images, "points": args.points, "s_per_image": wall / args.images,
           "cpu_s_per_image": cpu / args.images, "loadavg": os.getloadavg()}
    print("| images | points | s / image | CPU s / image | 300 images (s) | load |")
    print("|---:|---:|---:|---:|---:|---|")
    print(f"| {args.images} | {args.points} | {doc['s_per_image']:.3f} | "
          f"{doc['cpu_s_per_image']:.3f} | {300 * doc['s_per_image']:.0f} | "
          f"{' '.join(f'{x:.1f}' for x in doc['loadavg'])} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(doc, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
