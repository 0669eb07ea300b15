"""The map's pose noise of a recording (what ``map build`` records as ``pose_consistency``),
without building the map:

    python pose_consistency_of.py FORMAT RECORDING FRAMES EVERY OUT.json

FORMAT: a ``read_recording`` format (tum-rgbd, 7scenes, kitti); FRAMES: ``A:B`` of the
recording's frames the map uses; EVERY: its database selection (every N-th of those)."""
import json
import logging
import sys

from cloudvision_vps.mapstore.build import select
from cloudvision_vps.mapstore.build.consistency import pose_consistency
from cloudvision_vps.mapstore.build.pipeline import DEFAULT_VOXEL
from cloudvision_vps.mapstore.readers import read_recording


def main() -> int:
    logging.basicConfig(level=logging.INFO)
    fmt, source, frames, every, out = sys.argv[1:6]
    rec = read_recording(source, fmt)
    rec = rec.subset(select.parse_frame_range(frames, len(rec.frames)))
    T_world_cam = [f.T_world_cam for f in rec.frames]
    T_world_lidar = [f.T_world_lidar() for f in rec.frames] if rec.kind == "lidar" else None
    db = select.select_every(len(rec.frames), int(every))
    result = pose_consistency(rec, T_world_cam, T_world_lidar, db, DEFAULT_VOXEL[rec.kind])
    with open(out, "w") as f:
        json.dump(result, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
