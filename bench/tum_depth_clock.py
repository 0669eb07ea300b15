"""When a TUM recording's depth images were taken, from the map's own data: the pose
consistency of the map frames (``mapstore.build.consistency``: each sampled database frame's
depth registered by ICP against its neighbours' depth, all placed with the given poses) with
the depth placed at its colour image's pose (the map build's default) and on the trajectory
at its own time stamp plus each offset (``BuildOptions.depth_time_offset``).

    python bench/tum_depth_clock.py [--tum ../shared/data/tum-fr1-rpy] [--offsets-ms 0,-10,-20,-25,-30,-40]

Uses the map frames of the protocol (``map_frames.txt``) and its database images
(``db_frames.txt``), never a query. A smaller correction means the depth agrees better with
its neighbours: the offset that minimises it is the depth clock against the pose source's
(here the motion capture's, interpolated at the colour stamps). Prints a table and the JSON.
About 35 s per row on one core.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path


def scan(folder: Path, offsets_ms: list[float | None]) -> list[dict]:
    from cloudvision_vps.evaluation.maps import frames_at
    from cloudvision_vps.mapstore.build.consistency import pose_consistency
    from cloudvision_vps.mapstore.build.pipeline import DEFAULT_VOXEL
    from cloudvision_vps.mapstore.readers import read_recording

    rec = read_recording(folder, "tum-rgbd")
    rec = rec.subset(frames_at(rec, folder / "map_frames.txt"))
    db = frames_at(rec, folder / "db_frames.txt")
    T_world_cam = [f.T_world_cam for f in rec.frames]
    out = []
    for off in offsets_ms:
        c = pose_consistency(rec, T_world_cam, None, db, DEFAULT_VOXEL["depth"],
                             None if off is None else off / 1e3)
        out.append({"depth_time_offset_ms": off, "frames": c["frames"],
                    "median_r_deg": c["median_r_deg"], "rms_r_deg": c["rms_r_deg"],
                    "median_t_cm": 100 * c["median_t_m"], "rms_t_cm": 100 * c["rms_t_m"],
                    "outliers": len(c["outliers"])})
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tum", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/tum-fr1-rpy")
    p.add_argument("--offsets-ms", default="0,-10,-20,-25,-30,-40",
                   help="depth_time_offset values (ms) after the default placement")
    args = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rows = scan(args.tum, [None] + [float(x) for x in args.offsets_ms.split(",")])
    lines = ["| depth placed at | frames | median / rms correction (deg) | median / rms correction (cm) |",
             "|---|---:|---:|---:|"]
    for r in rows:
        off = r["depth_time_offset_ms"]
        where = "its colour image's pose" if off is None else f"its own stamp {off:+g} ms"
        lines.append(f"| {where} | {r['frames']} | {r['median_r_deg']:.3f} / {r['rms_r_deg']:.3f} | "
                     f"{r['median_t_cm']:.2f} / {r['rms_t_cm']:.2f} |")
    print("\n".join(lines))  # noqa: T201 (a bench prints its table)
    print(json.dumps(rows))  # noqa: T201


if __name__ == "__main__":
    main()
