"""``build_map(recording, options) -> MapData``: the map-building recipe.

1. frames (``frames``) -> 2. poses (given or kiss-icp) -> 3. points in the map frame
(LiDAR scans, back-projected depth with the flying-pixel filter, or the folder's cloud),
voxel-downsampled in chunks unless ``raw`` -> 4. optional statistical outlier removal ->
5. database images (every N-th / min motion / list) -> 6. the poses checked against the range
data (``consistency.py``: the map's pose noise, recorded for the engine's covariance) ->
7. co-visibility -> MapData -> 8. calibration refinement of the database camera
(``calibration``; auto: kept when it helps).
LiDAR scans: after 3/4, points on things that moved during the recording are removed (free-space
carving, ``dynamic.py``; ``remove_dynamic=False`` keeps them) and each database image's
co-visibility drops the points its own scan saw hidden behind a mover.
"""
from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Pose

from ..readers.recording import Recording, RecordingError
from . import select
from .consistency import pose_consistency
from .covis import covisibility
from .depth import depth_to_points
from .dynamic import DynamicOptions, filter_covisibility, remove_dynamic
from .poses import depth_poses
from .voxel import remove_statistical_outliers, voxel_downsample

log = logging.getLogger(__name__)

#: Default voxel sizes (metres) by range-data kind, chosen by measurement on the synthetic
#: world (tests/mapstore/measure_world.py):
#: - LiDAR 5 cm: median distance of map points to the true mesh is 5.6 mm at 2, 5 and 10 cm
#:   alike (the 1 cm range noise dominates), 5 cm keeps ~8,000 co-visible points per 640x480
#:   image (one every ~6 px) with 24x fewer points than the raw scans; 10 cm leaves ~1,900.
#: - depth 2 cm (with the 1 % flying-pixel filter): on Kinect-like depth the map rendered with
#:   a nearest-point z-buffer sits 1.5 mm in front of the truth (raw 1 cm map: 8 mm; 2 % filter
#:   at 1 cm: 6.5 mm); the 1 % filter keeps 92 % of the real 7-Scenes depth pixels.
DEFAULT_VOXEL = {"lidar": 0.05, "depth": 0.02, "cloud": 0.05, "images": 0.05}
CHUNK_POINTS = 4_000_000  # raw points buffered before an intermediate downsampling


@dataclass
class BuildOptions:
    frames: str | None = None            # "A:B[:S]" slice over the recording's frames
    every: int | None = None             # database = every N-th selected frame
    min_dist: float = 0.0                # database by motion: metres ...
    min_angle: float = 0.0               # ... or degrees since the last database image
    db_list: str | None = None           # file of database image names / indices
    voxel: float | None = None           # metres; None = DEFAULT_VOXEL[kind]
    raw: bool = False                    # keep raw points (no voxel downsampling)
    poses: str = "given"                 # "given" | "kiss-icp"
    min_range: float = 0.0               # metres, range data closer than this is dropped
    max_range: float | None = None       # metres, farther is dropped (None: keep all)
    outlier_removal: bool = False        # open3d statistical outlier removal
    outlier_neighbors: int = 20
    outlier_std: float = 2.0
    flying_threshold: float | None = 0.01  # relative depth jump; None disables the filter
    depth_stride: int = 1                # back-project every N-th depth pixel per direction
    covis_max_range: float | None = None  # None: max_range, else 100 m (LiDAR) / 10 m (depth)
    covis_scale: float = 0.5
    covis_splat: int = 0                 # minimum splat radius (low-res pixels)
    covis_rel_tol: float = 0.05
    covis_abs_tol: float = 0.05
    remove_dynamic: bool = True          # LiDAR: remove points on moving objects (dynamic.py)
    dynamic_scan_step: int = 2           # ... testing with every N-th scan (5 Hz of a 10 Hz LiDAR)
    calibration: str = "auto"            # database camera refinement: "auto" | "on" | "off"
    pose_check: bool = True              # register database frames' range data (pose noise)
    depth_time_offset: float | None = None  # s: depth placed on the trajectory at its own stamp + this (None: at its colour image's pose)
    progress: bool = False
    stats: dict = field(default_factory=dict, repr=False)  # filled in: timings, counts


def _progress(it, enabled: bool, **kw):
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, leave=False, **kw)


def _check_rigid(T: Pose | None, where: str) -> None:
    if T is None:
        raise RecordingError(where, "frame has no pose")
    err = np.abs(T.R @ T.R.T - np.eye(3)).max()
    if err > 1e-3 or np.linalg.det(T.R) <= 0:
        raise RecordingError(where, f"pose is not a rigid transform (max |R R^T - I| = {err:.2e})")


class _Accumulator:
    """Collects points (+ intensity) and downsamples in chunks to bound memory."""

    def __init__(self, voxel: float | None):
        self.voxel = voxel
        self.parts, self.vals, self.weights, self.buffered = [], [], [], 0

    def add(self, pts: np.ndarray, val: np.ndarray | None) -> None:
        self.parts.append(np.asarray(pts, np.float64))
        self.vals.append(None if val is None else np.asarray(val, np.float64))
        self.weights.append(np.ones(len(pts)))
        self.buffered += len(pts)
        if self.voxel and self.buffered > CHUNK_POINTS:
            self._reduce()

    def _reduce(self) -> None:
        p = np.concatenate(self.parts) if self.parts else np.zeros((0, 3))
        w = np.concatenate(self.weights) if self.weights else np.zeros(0)
        has_v = all(v is not None for v in self.vals) and self.vals
        v = np.concatenate(self.vals) if has_v else None
        c, cnt, vv = voxel_downsample(p, self.voxel, w, v)
        self.parts, self.weights, self.vals, self.buffered = [c], [cnt], [vv], len(c)

    def result(self) -> tuple[np.ndarray, np.ndarray | None]:
        if self.voxel:
            self._reduce()
        p = np.concatenate(self.parts) if self.parts else np.zeros((0, 3))
        has_v = bool(self.vals) and all(v is not None for v in self.vals)
        return p, (np.concatenate(self.vals) if has_v else None)


def _accumulate(rec: Recording, T_world_cam: list[Pose], T_world_lidar: list[Pose] | None,
                opt: BuildOptions, voxel: float | None) -> tuple[np.ndarray, np.ndarray | None]:
    acc = _Accumulator(voxel)
    kind = rec.kind
    if kind == "cloud":
        pts, val = rec.world_cloud()
        acc.add(pts, val)
    elif kind == "lidar":
        for i in _progress(range(len(rec.frames)), opt.progress, desc="scans", unit="scan"):
            f = rec.frames[i]
            if i and f.lidar.same_scan(rec.frames[i - 1].lidar):
                continue  # the same scan in another camera's frame: accumulated once
            pts, inten = f.lidar.load()
            if len(pts) == 0:
                raise RecordingError(f.lidar.source, "scan is empty")
            r = np.linalg.norm(pts, axis=1)
            keep = r >= opt.min_range
            if opt.max_range:
                keep &= r <= opt.max_range
            T = T_world_lidar[i]
            acc.add(T.transform(pts[keep]), None if inten is None else inten[keep])
    elif kind == "depth":
        T_world_depth = depth_poses(rec, T_world_cam, opt.depth_time_offset)
        for i in _progress(range(len(rec.frames)), opt.progress, desc="depth", unit="frame"):
            f = rec.frames[i]
            d = f.depth.load()
            try:
                pts, _ = depth_to_points(d, f.depth.camera, opt.flying_threshold,
                                         min_depth=opt.min_range,
                                         max_depth=opt.max_range or np.inf,
                                         stride=opt.depth_stride)
            except ValueError as exc:
                raise RecordingError(f.depth.source, str(exc)) from None
            acc.add(T_world_depth[i].transform(pts), None)
    else:
        raise RecordingError(rec.source, "the recording has no range data (no scans, depth or cloud)")
    return acc.result()


def _database(rec: Recording, T_world_cam: list[Pose], opt: BuildOptions) -> list[int]:
    n = len(rec.frames)
    if opt.db_list:
        return select.select_from_list(Path(opt.db_list), [f.name for f in rec.frames])
    if opt.min_dist > 0 or opt.min_angle > 0:
        return select.select_by_motion(T_world_cam, opt.min_dist, opt.min_angle)
    return select.select_every(n, opt.every or 1)


def build_map(recording: Recording, options: BuildOptions | None = None):
    """Build a map (``cloudvision_vps.mapstore.format.MapData``) from a recording."""
    from cloudvision_vps.mapstore.format import DatabaseImage, MapData

    opt = options or BuildOptions()
    t0 = time.perf_counter()
    timings = {}
    rec = recording
    if not rec.frames:
        raise RecordingError(rec.source, "recording has no frames")
    if opt.frames:
        rec = rec.subset(select.parse_frame_range(opt.frames, len(rec.frames)))
    kind = rec.kind
    # ---- poses
    T_world_lidar = None
    if opt.poses == "kiss-icp":
        from .poses import camera_poses_from_lidar, kiss_icp_poses

        T_world_lidar = kiss_icp_poses(rec, max_range=opt.max_range, min_range=opt.min_range,
                                       progress=opt.progress)
        T_world_cam = camera_poses_from_lidar(rec, T_world_lidar)
    elif opt.poses == "given":
        for f in rec.frames:
            _check_rigid(f.T_world_cam, f.image_path or f"{rec.source}:{f.name}")
        T_world_cam = [f.T_world_cam for f in rec.frames]
        if kind == "lidar":
            T_world_lidar = [f.T_world_lidar() for f in rec.frames]
    else:
        raise ValueError(f"unknown pose source {opt.poses!r}; valid: given, kiss-icp")
    timings["poses_s"] = time.perf_counter() - t0
    # ---- points
    voxel = None if opt.raw else (opt.voxel or DEFAULT_VOXEL[kind])
    t1 = time.perf_counter()
    pts, inten = _accumulate(rec, T_world_cam, T_world_lidar, opt, voxel)
    n_before = len(pts)
    if opt.outlier_removal and len(pts):
        keep = remove_statistical_outliers(pts, opt.outlier_neighbors, opt.outlier_std)
        pts = pts[keep]
        inten = inten[keep] if inten is not None else None
    if len(pts) == 0:
        raise RecordingError(rec.source, "no map points (all range data filtered out?)")
    timings["points_s"] = time.perf_counter() - t1
    dyn = None
    if opt.remove_dynamic and kind == "lidar":
        t3 = time.perf_counter()
        dyn_opt = DynamicOptions(scan_step=opt.dynamic_scan_step)
        once = [i for i, f in enumerate(rec.frames)  # a scan shared by cameras' frames: once
                if not (i and f.lidar.same_scan(rec.frames[i - 1].lidar))]
        keep, dyn = remove_dynamic(pts, [rec.frames[i].lidar for i in once],
                                   [T_world_lidar[i] for i in once], voxel or 0.05, dyn_opt,
                                   opt.progress)
        pts, inten = pts[keep], (inten[keep] if inten is not None else None)
        timings["dynamic_s"] = time.perf_counter() - t3
    # ---- database images
    db = _database(rec, T_world_cam, opt)
    images = []
    for i in _progress(db, opt.progress, desc="images", unit="img"):
        f = rec.frames[i]
        images.append(DatabaseImage(name=f.name, camera=f.camera, T_map_cam=T_world_cam[i],
                                    data=f.load_image(), timestamp=f.timestamp))
    # ---- the poses against the range data: the map's pose noise
    consistency = None
    if opt.pose_check:
        t4 = time.perf_counter()
        consistency = pose_consistency(rec, T_world_cam, T_world_lidar, db,
                                       voxel or DEFAULT_VOXEL[kind], opt.depth_time_offset)
        timings["pose_check_s"] = time.perf_counter() - t4
    # ---- co-visibility
    t2 = time.perf_counter()
    points = pts.astype(np.float32)
    cmax = opt.covis_max_range or opt.max_range or (100.0 if kind in ("lidar", "cloud") else 10.0)
    indptr, indices = covisibility(
        points, [im.camera for im in images], [im.T_map_cam for im in images],
        progress=opt.progress, max_range=cmax, scale=opt.covis_scale, splat=opt.covis_splat,
        rel_tol=opt.covis_rel_tol, abs_tol=opt.covis_abs_tol, spacing=voxel or 0.05,
    )
    if dyn is not None and dyn["dynamic_removed"]:
        indptr, indices, dyn["covis_dropped"] = filter_covisibility(
            indptr, indices, points, [rec.frames[i].lidar for i in db], [T_world_lidar[i] for i in db],
            voxel or 0.05, dyn_opt)
    timings["covis_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    opt.stats.update(timings, points_before_outliers=n_before, num_points=len(points),
                     num_images=len(images), num_frames=len(rec.frames), voxel=voxel,
                     dynamic=dyn)
    build = {k: v for k, v in asdict(opt).items() if k not in ("stats", "progress")}
    build.update(voxel_used=voxel, kind=kind, num_frames=len(rec.frames))
    meta = {
        "source": {"path": str(recording.source), "format": recording.format,
                   **{k: v for k, v in recording.metadata.items() if _jsonable(v)}},
        "build": build, "timings": {k: round(v, 3) for k, v in timings.items()},
    }
    if dyn is not None:
        meta["dynamic"] = dyn
    if consistency is not None:
        meta["pose_consistency"] = consistency
    m = MapData(points=points, images=images, covis_indptr=indptr, covis_indices=indices,
                intensity=None if inten is None else inten.astype(np.float32), metadata=meta)
    _refine_calibration(m, kind, opt)
    log.info("map: %d points, %d images, %.1f s", len(points), len(images), time.perf_counter() - t0)
    return m


def _refine_calibration(m, kind: str, opt: BuildOptions) -> None:
    """Calibration refinement (``calibration.py``): "auto" runs it on depth / LiDAR recordings
    with >= 3 database images and keeps it when it helps on held-out images; "on" keeps it
    always (and fails loudly). The co-visibility stays the one computed with the recorded
    camera (the correction moves projections by a few pixels; the engine projects again)."""
    if opt.calibration not in ("auto", "on", "off"):
        raise ValueError(f"calibration must be auto, on or off, got {opt.calibration!r}")
    if opt.calibration == "off" or (opt.calibration == "auto" and (kind not in ("depth", "lidar")
                                                                   or m.num_images < 3)):
        return
    from .calibration import refine_calibration

    t = time.perf_counter()
    try:
        rep = refine_calibration(m, apply="auto" if opt.calibration == "auto" else True,
                                 progress=opt.progress)
    except ValueError as exc:
        if opt.calibration == "on":
            raise
        log.warning("calibration refinement skipped: %s", exc)
        m.metadata["calibration_refinement"] = {"applied": False, "error": str(exc)}
        return
    opt.stats["calibration_s"] = time.perf_counter() - t
    m.metadata["timings"]["calibration_s"] = round(opt.stats["calibration_s"], 3)


def _jsonable(v) -> bool:
    return isinstance(v, (str, int, float, bool, type(None), list, dict))
