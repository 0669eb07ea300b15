"""Query sets with ground truth: a synthetic robot run, the 7-Scenes split, any image folder
with a poses file, and images without ground truth (negatives: queries from another place).

Robot run (what ``cloudvision world generate`` writes under ``DIR/robot``):

    images/NNNNNN.png   colour images
    camera.json         ``Camera.to_dict()``
    poses.txt           ``name tx ty tz qx qy qz qw`` per line, camera-to-map (T_map_cam)

7-Scenes protocol (``frame-NNNNNN.{color.png|color.jpg, pose.txt}``, poses camera-to-world):
the database is every ``step``-th frame counted from the first one (150, 160, ..., 190 for the
shared redkitchen frames), the queries are all the other frames. The colour camera is the
nominal PINHOLE 525 / 525 / 320 / 240 (7-Scenes gives no colour calibration). Ground-truth
rotations drift off SO(3) (det down to ~0.9995): each one is projected onto SO(3) here, before
any error is computed.

Poses file (``read_pose_file_queries``): ``name tx ty tz qx qy qz qw`` lines, camera-to-map
(TUM's trajectory form; ``#`` comments). ``name`` is an image file of the folder (with or
without its extension), or a timestamp of the folder's TUM ``rgb.txt``. The camera is given.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, project_to_so3

#: Nominal 7-Scenes colour intrinsics (fx, fy, cx, cy) at 640 x 480.
SEVEN_SCENES_COLOR = (525.0, 525.0, 320.0, 240.0)
SEVEN_SCENES_SIZE = (640, 480)
_FRAME_RE = re.compile(r"^frame-(\d+)\.pose\.txt$")


class QuerySetError(ValueError):
    """Bad query-set input: names the file and the problem."""

    def __init__(self, file: str | Path, problem: str):
        self.file = str(file)
        self.problem = problem
        super().__init__(f"{self.file}: {problem}")


@dataclass(frozen=True)
class Query:
    """One query image with its camera and ground-truth camera-to-map pose."""

    name: str
    image_path: Path
    camera: Camera
    T_map_cam: Pose | None  # None: no ground truth (a negative: the place is not in the map)

    def load_rgb(self) -> np.ndarray:
        """The image as (H, W, 3) uint8 RGB; QuerySetError if it cannot be read."""
        return load_rgb(self.image_path, self.camera)


@dataclass
class QuerySet:
    """Queries in order, with where they came from."""

    queries: list[Query]
    source: str
    format: str  # "robot" | "7scenes" | "poses" | "negatives"
    metadata: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.queries)

    def head(self, n: int | None) -> "QuerySet":
        """The first ``n`` queries (all when ``n`` is None), spread evenly if ``n`` < len."""
        if n is None or n >= len(self.queries):
            return self
        if n <= 0:
            raise ValueError(f"max queries must be positive, got {n}")
        idx = np.unique(np.linspace(0, len(self.queries) - 1, n).round().astype(int))
        return QuerySet([self.queries[i] for i in idx], self.source, self.format,
                        {**self.metadata, "subsampled_from": len(self.queries)})


def load_rgb(path: Path, camera: Camera | None = None) -> np.ndarray:
    """Decode an image file to (H, W, 3) uint8 RGB, checking its size against ``camera``."""
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise QuerySetError(path, "cannot read the image (missing or not an image file)")
    if camera is not None and (bgr.shape[1], bgr.shape[0]) != camera.size:
        raise QuerySetError(
            path, f"image is {bgr.shape[1]}x{bgr.shape[0]}, camera says {camera.width}x{camera.height}"
        )
    return np.ascontiguousarray(bgr[:, :, ::-1])


# --------------------------------------------------------------------------- robot run
def read_robot_run(folder: str | Path) -> QuerySet:
    """Read a synthetic robot run: ``folder`` holds ``poses.txt`` or is a world folder
    whose ``robot/`` subfolder does."""
    from cloudvision_vps.client.posesfile import parse_pose_line

    root = Path(folder)
    if not (root / "poses.txt").is_file() and (root / "robot" / "poses.txt").is_file():
        root = root / "robot"
    cam_file, poses_file = root / "camera.json", root / "poses.txt"
    for f in (cam_file, poses_file):
        if not f.is_file():
            raise QuerySetError(f, "missing (a robot run needs camera.json and poses.txt)")
    try:
        camera = Camera.from_dict(json.loads(cam_file.read_text()))
    except (ValueError, TypeError) as exc:
        raise QuerySetError(cam_file, f"not a valid camera: {exc}") from None
    queries = []
    for lineno, line in enumerate(poses_file.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            name, T = parse_pose_line(line, "cloudvision")
        except ValueError as exc:
            raise QuerySetError(poses_file, f"line {lineno}: {exc}") from None
        image = root / "images" / name
        if not image.is_file():
            raise QuerySetError(image, f"listed in {poses_file.name} line {lineno} but missing")
        queries.append(Query(name, image, camera, T))
    if not queries:
        raise QuerySetError(poses_file, "no poses")
    return QuerySet(queries, str(root), "robot")


# --------------------------------------------------------------------------- 7-Scenes
def read_7scenes_pose(path: Path) -> Pose:
    """A 7-Scenes ``frame-*.pose.txt`` (4x4 camera-to-world) with R projected onto SO(3)."""
    try:
        T = np.loadtxt(path, dtype=np.float64)
    except ValueError as exc:
        raise QuerySetError(path, f"not a 4x4 matrix: {exc}") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise QuerySetError(path, f"expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if abs(np.linalg.det(R) - 1.0) > 0.01:
        raise QuerySetError(path, f"rotation determinant {np.linalg.det(R):.4f} is far from 1")
    return Pose(project_to_so3(R), T[:3, 3])


def seven_scenes_frames(folder: str | Path) -> list[tuple[int, Path]]:
    """(frame number, pose file) for every frame in ``folder``, sorted by number."""
    root = Path(folder)
    if not root.is_dir():
        raise QuerySetError(root, "not a folder")
    frames = sorted(
        (int(m.group(1)), p) for p in root.iterdir() if (m := _FRAME_RE.match(p.name))
    )
    if not frames:
        raise QuerySetError(root, "no frame-NNNNNN.pose.txt files (not a 7-Scenes sequence)")
    return frames


def seven_scenes_split(numbers: list[int], step: int = 10) -> tuple[list[int], list[int]]:
    """(database, queries) frame numbers: every ``step``-th frame from the first one is a
    database frame, the rest are queries."""
    if step < 2:
        raise ValueError(f"database step must be >= 2 (else there are no queries), got {step}")
    first = min(numbers)
    db = [n for n in numbers if (n - first) % step == 0]
    return db, [n for n in numbers if (n - first) % step != 0]


def read_7scenes_queries(
    folder: str | Path, step: int | None = 10, exclude_names: set[str] | None = None
) -> QuerySet:
    """The 7-Scenes query split of ``folder`` (see the module doc); ``step=None``: every frame
    of the folder is a query (an explicit query set, evaluated whole).

    ``exclude_names``: database image names of the map actually used (e.g. ``frame-000150.color.png``
    or ``frame-000150``). With a ``step``, a query whose frame is among them raises
    QuerySetError, because a database image used as a query would make the numbers
    meaningless; with ``step=None`` those frames are left out and listed in
    ``metadata["excluded_database_frames"]`` (the caller reports them).
    """
    frames = seven_scenes_frames(folder)
    numbers = [n for n, _ in frames]
    query_numbers = numbers if step is None else seven_scenes_split(numbers, step)[1]
    wanted = set(query_numbers)
    camera = Camera.pinhole(*SEVEN_SCENES_SIZE, *SEVEN_SCENES_COLOR)
    excluded = {_frame_stem(n) for n in (exclude_names or set())}
    queries, left_out = [], []
    for n, pose_file in frames:
        if n not in wanted:
            continue
        stem = pose_file.name[: -len(".pose.txt")]
        image = next(
            (pose_file.with_name(f"{stem}.color.{ext}") for ext in ("png", "jpg")
             if pose_file.with_name(f"{stem}.color.{ext}").is_file()), None
        )
        if image is None:
            raise QuerySetError(pose_file.with_name(f"{stem}.color.png"), "missing colour image")
        if stem in excluded:
            if step is None:
                left_out.append(image.name)
                continue
            raise QuerySetError(image, "query frame is also a database image of the map")
        queries.append(Query(image.name, image, camera, read_7scenes_pose(pose_file)))
    if not queries:
        raise QuerySetError(folder, "no query frames (all are database images of the map)")
    meta = {"database_step": step, "database_frames": sorted(set(numbers) - wanted)}
    if step is None:
        meta["excluded_database_frames"] = left_out
    return QuerySet(queries, str(Path(folder)), "7scenes", meta)


def _frame_stem(name: str) -> str:
    """'frame-000150.color.png' / 'frame-000150.png' / 'frame-000150' -> 'frame-000150'."""
    base = Path(name).name
    m = re.match(r"^(frame-\d+)", base)
    return m.group(1) if m else base.split(".")[0]


# --------------------------------------------------------------------------- poses file
IMAGE_EXTS = (".png", ".jpg", ".jpeg")


def _tum_rgb_list(folder: Path) -> dict[str, Path]:
    """timestamp text -> image path of a TUM ``rgb.txt`` in ``folder`` (empty without one)."""
    lst = folder / "rgb.txt"
    out: dict[str, Path] = {}
    if lst.is_file():
        for line in lst.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2 and not parts[0].startswith("#"):
                out[parts[0]] = folder / parts[1]
    return out


def _resolve_image(folder: Path, name: str, tum: dict[str, Path]) -> Path | None:
    for cand in [folder / name, *(folder / f"{name}{e}" for e in IMAGE_EXTS)]:
        if cand.is_file():
            return cand
    return tum.get(name)


def read_pose_file_queries(folder: str | Path, poses_file: str | Path, camera: Camera,
                           fmt: str = "poses", pose_format: str = "cloudvision") -> QuerySet:
    """Queries = the images of ``folder`` named in ``poses_file``, all seen by ``camera``;
    every listed image is a query. ``pose_format``: ``cloudvision`` or ``tum`` (``name tx ty
    tz qx qy qz qw``, camera-to-map, see the module doc), ``hloc`` (``name qw qx qy qz tx ty
    tz``, map-to-camera), ``kitti`` (3x4 camera-to-map, line k = the k-th image of ``folder``
    by name); the layouts of ``cloudvision_vps.client.posesfile``."""
    from cloudvision_vps.client.posesfile import parse_pose_line

    root, poses_file = Path(folder), Path(poses_file)
    if not root.is_dir():
        raise QuerySetError(root, "query folder not found")
    if not poses_file.is_file():
        raise QuerySetError(poses_file, "poses file not found")
    tum = _tum_rgb_list(root)
    ordered = sorted(p.name for p in root.iterdir() if p.suffix.lower() in IMAGE_EXTS)
    queries = []
    for lineno, line in enumerate(poses_file.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            _, T = parse_pose_line(line, pose_format)
        except ValueError as exc:
            raise QuerySetError(poses_file, f"line {lineno}: {exc}") from None
        if pose_format == "kitti":
            if len(queries) >= len(ordered):
                raise QuerySetError(poses_file, f"line {lineno}: more poses than the "
                                                f"{len(ordered)} images of {root}")
            parts = [ordered[len(queries)]]
        image = _resolve_image(root, parts[0], tum)
        if image is None:
            raise QuerySetError(poses_file, f"line {lineno}: no image {parts[0]!r} in {root} "
                                "(file name, name without extension, or rgb.txt timestamp)")
        queries.append(Query(parts[0], image, camera, T))
    if not queries:
        raise QuerySetError(poses_file, "no poses")
    return QuerySet(queries, str(root), fmt, {"poses_file": str(poses_file)})


# --------------------------------------------------------------------------- negatives
def read_negatives(folder: str | Path, camera: Camera, max_images: int | None = None) -> QuerySet:
    """Images without ground truth (queries from a place that is not in the map): every
    image of ``folder`` (of ``folder/rgb`` for a TUM sequence, the ``*.color.*`` frames of a
    7-Scenes sequence), sorted by name, ``max_images`` of them evenly spread."""
    root = Path(folder)
    if (root / "rgb").is_dir():
        root = root / "rgb"
    if not root.is_dir():
        raise QuerySetError(folder, "negatives folder not found")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() in IMAGE_EXTS and
                   not p.name.endswith((".depth.png",)))
    if not files:
        raise QuerySetError(root, "no images (.png / .jpg)")
    qs = QuerySet([Query(p.name, p, camera, None) for p in files], str(root), "negatives")
    return qs.head(max_images)


def read_robot_negatives(folder: str | Path, max_images: int | None = None) -> QuerySet:
    """The images of a robot run (``camera.json`` + ``images/``, e.g. a synthetic world's
    ``robot/`` of another place) as negatives, with the run's camera; its poses are not read."""
    root = Path(folder)
    cam_file = root / "camera.json"
    try:
        camera = Camera.from_dict(json.loads(cam_file.read_text()))
    except (OSError, ValueError, TypeError) as exc:
        raise QuerySetError(cam_file, f"not a valid camera: {exc}") from None
    return read_negatives(root / "images" if (root / "images").is_dir() else root, camera, max_images)


def read_queries(folder: str | Path, fmt: str = "auto", **kwargs) -> QuerySet:
    """Read a query set, detecting the format ("robot" or "7scenes") when ``fmt`` is "auto"."""
    root = Path(folder)
    readers = {"robot": read_robot_run, "7scenes": read_7scenes_queries}
    if fmt == "auto":
        if (root / "poses.txt").is_file() or (root / "robot" / "poses.txt").is_file():
            fmt = "robot"
        elif root.is_dir() and any(_FRAME_RE.match(p.name) for p in root.iterdir()):
            fmt = "7scenes"
        else:
            raise QuerySetError(root, "neither a robot run (poses.txt) nor a 7-Scenes sequence")
    if fmt not in readers:
        raise ValueError(f"unknown query format {fmt!r}; valid: auto, {', '.join(readers)}")
    return readers[fmt](root, **kwargs) if fmt == "7scenes" else readers[fmt](root)
