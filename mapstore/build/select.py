"""Frame selection (``--frames A:B``) and database-image selection (every N-th, by minimum
distance/angle between database images, or a list file)."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence


from cloudvision_vps.geometry import Pose


def parse_frame_range(spec: str, n: int) -> list[int]:
    """'A:B' or 'A:B:S' (Python slice over frame indices, ends optional) -> indices."""
    parts = spec.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"frame range must be A:B or A:B:S, got {spec!r}")
    try:
        vals = [int(x) if x.strip() else None for x in parts]
    except ValueError:
        raise ValueError(f"frame range must be integers A:B[:S], got {spec!r}") from None
    idx = list(range(n))[slice(*vals)]
    if not idx:
        raise ValueError(f"frame range {spec!r} selects no frames out of {n}")
    return idx


def select_every(n: int, every: int) -> list[int]:
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    return list(range(0, n, every))


def select_by_motion(poses: Sequence[Pose], min_dist: float = 0.0, min_angle_deg: float = 0.0) -> list[int]:
    """Greedy key-frame selection: keep frame 0, then each frame whose camera moved more than
    ``min_dist`` metres OR turned more than ``min_angle_deg`` from the last kept frame."""
    if not poses:
        return []
    keep = [0]
    for i in range(1, len(poses)):
        dt, dr = poses[keep[-1]].distance(poses[i])
        if (min_dist > 0 and dt >= min_dist) or (min_angle_deg > 0 and dr >= min_angle_deg):
            keep.append(i)
    return keep


def select_from_list(path: Path, names: Sequence[str]) -> list[int]:
    """A file of image names (or frame indices), one a line ('#' comments) -> indices."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: database list not found")
    lookup = {n: i for i, n in enumerate(names)}
    stems = {Path(n).stem: i for i, n in enumerate(names)}
    out = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if s in lookup:
            out.append(lookup[s])
        elif Path(s).name in lookup:
            out.append(lookup[Path(s).name])
        elif Path(s).stem in stems:
            out.append(stems[Path(s).stem])
        elif s.isdigit() and int(s) < len(names):
            out.append(int(s))
        else:
            raise ValueError(f"{path}:{k}: {s!r} is not a frame of the recording")
    if not out:
        raise ValueError(f"{path}: lists no images")
    return sorted(set(out))
