"""Training pairs from a real posed RGB-D recording (TUM RGB-D layout): two colour frames a few
frames apart and the pixel correspondences between them, from the depth and the poses.

Only the protocol's map frames are read (``map_frames.txt``, the first half in time of
tum-fr1-rpy); a frame listed in ``queries_gt.txt`` is refused, so that no query image is ever
trained on. The recording comes through the product's reader
(``cloudvision_vps.mapstore.readers.read_recording(DIR, "tum-rgbd", camera=...)``) with the
colour camera given as a COLMAP spec (default: TUM's published, distorted freiburg1 calibration).

Geometry, as the map builder does it (``mapstore/build/pipeline.py``): each depth image is
back-projected with the DEPTH camera (the reader's pinhole 525 / 525 / 319.5 / 239.5), flying
pixels removed (``flying_pixel_mask``), the points taken in the colour camera's frame at the
colour time stamp, and splatted into the distorted colour camera (nearest pixel, z-buffer):
that is the colour frame's depth, so correspondences follow the map points the engine aligns.
Then ``pairs.correspondences`` moves A's pixels into B (colour camera unproject / project,
depth occlusion test). Pairs are ``crop_hw`` windows like the synthetic ones: a random window of
A and the window of B centred on where it lands (with jitter).

``pose_time_offset_s``: the ground truth is interpolated at ``t_rgb + offset``. The dataset
README found estimated poses closest to the ground truth read 5-10 ms early; for these
correspondences (depth attached at the colour time stamp, as the map builder does) offset 0
gave the lowest photometric error of the warped pairs (75 fixed pair windows of frames 0..300:
median 13.6 grey levels at 0, 14.5-15.6 at -5..-15 ms, 14.8-17.3 at +5..+20 ms), so 0 is the
default.

``refine``: the ground truth (motion capture, 0.3-0.5 deg of noise from its time stamps) puts
B's landing points 2-5 px off (measured against SIFT matches: median 2.3 px at a gap of 3
frames, 4-5.5 px at 10-30), too much for the stride-1 level. So T_a_b is refined per pair:
SIFT matches of A (with depth) and B, inliers of the ground-truth pose within
``refine_gate_px[0]``, then Levenberg-Marquardt (``cv2.solvePnPRefineLM`` on undistorted rays)
with the inliers re-selected at each radius of ``refine_gate_px``. A pair is skipped when
fewer than ``refine_min_inliers`` remain or the refined pose moves farther than
``refine_max_change`` from the ground truth (then the matches, not the pose, are suspect).

Pixel convention: OpenCV (the centre of the top-left pixel is (0, 0)).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, rotation_angle_deg

from .pairs import Pair, transfer

logger = logging.getLogger(__name__)

#: TUM's published freiburg1 colour calibration (the dataset README), COLMAP FULL_OPENCV.
TUM_FR1_CAMERA = ("FULL_OPENCV:517.306408,516.469215,318.643040,255.313989,"
                  "0.262383,-0.953104,-0.005358,0.002628,1.163314,0,0,0")


@dataclass(frozen=True)
class RealPairConfig:
    crop_hw: tuple[int, int] = (192, 256)   # window (H, W) of each view, pixels
    gap: tuple[int, int] = (2, 30)          # frame gap between A and B, uniform in [lo, hi]
    crop_jitter_px: float = 24.0            # B's window: centred on A's landing point +- this
    scales: tuple[float, ...] = (0.625, 0.75, 0.875, 1.0)  # A resized by one of these (the
    #   engine runs the dense net at dense_max_side 480, i.e. 0.75 of 640 x 480) ...
    scale_ratio: tuple[float, float] = (0.9, 1.1)  # ... and B by A's scale x U(this)
    min_valid: float = 0.3                  # reject pairs with fewer valid correspondences
    depth_tolerance: tuple[float, float] = (0.03, 0.02)  # |z - z_B| < a + b * z_B (m)
    flying_threshold: float = 0.02          # as the map builder's default
    pose_time_offset_s: float = 0.0         # ground truth read at t_rgb + this (see below)
    refine: bool = True                     # refine T_a_b on SIFT matches (see below)
    refine_gate_px: tuple[float, ...] = (12.0, 6.0, 3.0)  # inlier radius of each LM round
    refine_min_inliers: int = 20            # fewer: the pair is skipped
    refine_max_change: tuple[float, float] = (0.05, 3.0)  # m, deg from the ground truth
    max_tries: int = 20


@dataclass
class RealFrames:
    """Map frames of a real recording: colour camera, poses T_world_cam, time stamps, loaders."""

    camera: Camera
    frames: list            # mapstore Frame objects (in time order)
    T_world_cam: list       # Pose per frame (at the offset time stamp)
    source: str

    def __len__(self) -> int:
        return len(self.frames)


def _query_clash(frames: list, path: Path) -> list[str]:
    """Names of ``frames`` listed in a query file (first column: a time stamp, a file name or a
    name without extension, as the eval's ``--gt`` reader takes them)."""
    stamps, names = [], set()
    for line in path.read_text().splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        token = line.split()[0]
        try:
            stamps.append(float(token))
        except ValueError:
            names.add(Path(token).name)
            names.add(Path(token).stem)
    stamps = np.sort(np.array(stamps)) if stamps else np.zeros(0)
    clash = []
    for f in frames:
        k = np.searchsorted(stamps, f.timestamp)
        near = any(abs(stamps[i] - f.timestamp) < 1e-4 for i in (k - 1, k) if 0 <= i < len(stamps))
        if near or f.name in names or Path(f.name).stem in names:
            clash.append(f.name)
    return clash


def tum_map_frames(folder: str | Path, camera_spec: str = TUM_FR1_CAMERA,
                   pose_time_offset_s: float = RealPairConfig.pose_time_offset_s) -> RealFrames:
    """The map frames (``map_frames.txt``) of a TUM protocol folder, never a query frame.

    Raises ValueError when a protocol file is missing or a map frame is also a query."""
    from cloudvision_vps.geometry import interpolate_poses
    from cloudvision_vps.mapstore.readers import read_recording
    from cloudvision_vps.mapstore.readers.common import (image_size, parse_camera_spec,
                                                         read_tum_trajectory)

    root = Path(folder)
    for name in ("map_frames.txt", "queries_gt.txt", "groundtruth.txt"):
        if not (root / name).is_file():
            raise ValueError(f"{root / name}: not found (real TUM pairs need the protocol's "
                             "map_frames.txt and queries_gt.txt)")
    probe = read_recording(root, "tum-rgbd")
    w, h = image_size(probe.frames[0].image_path)
    camera = parse_camera_spec(camera_spec, w, h, "camera")
    rec = read_recording(root, "tum-rgbd", camera=camera)
    stamps = np.array([f.timestamp for f in rec.frames])
    want = np.atleast_1d(np.loadtxt(root / "map_frames.txt", usecols=0, comments="#"))
    idx = [int(np.argmin(np.abs(stamps - t))) for t in want]
    if max(abs(stamps[i] - t) for i, t in zip(idx, want)) > 1e-4:
        raise ValueError(f"{root / 'map_frames.txt'}: a time stamp is not a frame of the recording")
    frames = [rec.frames[i] for i in sorted(set(idx))]
    clash = _query_clash(frames, root / "queries_gt.txt")
    if clash:
        raise ValueError(f"{root}: map frames {clash[:3]} are queries (queries_gt.txt)")
    t_gt, gt = read_tum_trajectory(root / "groundtruth.txt")
    t = np.array([f.timestamp for f in frames]) + pose_time_offset_s
    T_world_cam = interpolate_poses(t_gt, gt, np.clip(t, t_gt[0], t_gt[-1]))
    return RealFrames(camera, frames, list(T_world_cam), str(root))


def load_rgb(frame) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a mapstore Frame (the project's one decoder)."""
    from cloudvision_vps.geometry.imagefile import decode_image

    return decode_image(frame.load_image(), str(frame.image_path))


def colour_depth(frame, camera: Camera, flying_threshold: float = 0.02) -> np.ndarray:
    """(H, W) float32 z-depth in the colour camera (0 = none): the frame's depth back-projected
    with its depth camera (as the map builder does) and splatted into ``camera`` (nearest
    pixel, nearest point wins)."""
    from cloudvision_vps.mapstore.build.depth import depth_to_points

    pts, _ = depth_to_points(frame.depth.load(), frame.depth.camera, flying_threshold)
    pts = frame.depth.T_cam_depth.transform(pts.astype(np.float64))
    uv, ok = camera.project(pts)
    i = np.round(uv[:, 1]).astype(np.int64)
    j = np.round(uv[:, 0]).astype(np.int64)
    ok &= (i >= 0) & (i < camera.height) & (j >= 0) & (j < camera.width) & (pts[:, 2] > 0)
    flat = np.full(camera.height * camera.width, np.inf)
    np.minimum.at(flat, i[ok] * camera.width + j[ok], pts[ok, 2])
    flat[~np.isfinite(flat)] = 0.0
    return flat.reshape(camera.height, camera.width).astype(np.float32)


@dataclass
class _Cache:
    """Decoded frames (rgb, colour depth) by index and the colour camera's pixel rays."""

    rays: np.ndarray                      # (H, W, 3) unprojected pixel grid, z = 1
    frames: dict
    keypoints: dict = field(default_factory=dict)   # frame -> (uv (N, 2), descriptors (N, 128))
    poses: dict = field(default_factory=dict)       # (a, b) -> refined T_b_a or None
    grids: dict = field(default_factory=dict)       # scale -> (rays, full-res pixel positions)


def _cache(data: RealFrames) -> _Cache:
    cam = data.camera
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    rays = cam.unproject(np.stack([u.ravel(), v.ravel()], -1))
    return _Cache(rays.reshape(cam.height, cam.width, 3), {})


def crop_pair(data: RealFrames, a: int, b: int, rng: np.random.Generator,
              conf: RealPairConfig = RealPairConfig(), cache: _Cache | None = None
              ) -> Pair | None:
    """Map frames a, b as a ``conf.crop_hw`` pair: a random window of A, B's window centred on
    where A's window lands (+- ``crop_jitter_px``); correspondences only inside both windows.
    None when the pose refinement rejects the pair."""
    cache = cache or _cache(data)

    def get(k):
        if k not in cache.frames:
            f = data.frames[k]
            cache.frames[k] = (load_rgb(f), colour_depth(f, data.camera, conf.flying_threshold))
        return cache.frames[k]

    (rgb_a, depth_a), (rgb_b, depth_b) = get(a), get(b)
    T_a_b = data.T_world_cam[a].inverse() @ data.T_world_cam[b]
    if conf.refine:
        T_b_a = refine_relative_pose(data.camera, cache, a, b, T_a_b.inverse(), conf)
        if T_b_a is None:
            return None
        T_a_b = T_b_a.inverse()
    H, W = depth_a.shape
    s_a = float(conf.scales[int(rng.integers(len(conf.scales)))])
    s_b = s_a * float(rng.uniform(*conf.scale_ratio))
    rays, full_uv = _scaled_grid(data.camera, cache, s_a)      # A's grid at scale s_a
    Ha, Wa = rays.shape[:2]
    Hb, Wb = int(round(H * s_b)), int(round(W * s_b))
    h, w = conf.crop_hw
    if Ha < h or Wa < w or Hb < h or Wb < w:
        raise ValueError(f"real pairs: crop {conf.crop_hw} larger than the scaled image")
    y0 = int(rng.integers(0, Ha - h + 1))
    x0 = int(rng.integers(0, Wa - w + 1))
    src = np.round(full_uv[y0:y0 + h, x0:x0 + w]).astype(np.int64)  # nearest full-res pixel
    z = depth_a[np.clip(src[..., 1], 0, H - 1), np.clip(src[..., 0], 0, W - 1)]
    z = z.reshape(-1).astype(np.float64)
    points = rays[y0:y0 + h, x0:x0 + w].reshape(-1, 3) * z[:, None]
    uv_b, ok = transfer(points, data.camera, depth_b, T_a_b.inverse(), conf.depth_tolerance)
    ok &= z > 0
    uv_b = ((uv_b + 0.5) * s_b - 0.5).astype(np.float32)            # B's pixels at scale s_b
    uv_b, ok = uv_b.reshape(h, w, 2), ok.reshape(h, w)
    land = np.median(uv_b[ok], axis=0) if ok.any() else np.array([x0 + w / 2, y0 + h / 2])
    xb = int(np.clip(round(land[0] - w / 2 + rng.uniform(-1, 1) * conf.crop_jitter_px), 0, Wb - w))
    yb = int(np.clip(round(land[1] - h / 2 + rng.uniform(-1, 1) * conf.crop_jitter_px), 0, Hb - h))
    uv_b = uv_b - np.array([xb, yb], np.float32)
    ok &= ((uv_b[..., 0] >= 0) & (uv_b[..., 0] <= w - 1)
           & (uv_b[..., 1] >= 0) & (uv_b[..., 1] <= h - 1))
    img_a, img_b = _resize(rgb_a, Wa, Ha), _resize(rgb_b, Wb, Hb)
    return Pair(np.ascontiguousarray(img_a[y0:y0 + h, x0:x0 + w]),
                np.ascontiguousarray(img_b[yb:yb + h, xb:xb + w]), uv_b, ok, T_a_b)


def _resize(rgb: np.ndarray, w: int, h: int) -> np.ndarray:
    import cv2

    if rgb.shape[:2] == (h, w):
        return rgb
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)


def _scaled_grid(camera: Camera, cache: _Cache, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Rays (h, w, 3) of the pixel grid of the image resized by ``s`` and the full-resolution
    positions of those pixels (h, w, 2): ``x = (x_s + 0.5) / s - 0.5`` (cached per scale)."""
    if s == 1.0:
        h, w = cache.rays.shape[:2]
        if "full_uv" not in cache.grids:
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            cache.grids["full_uv"] = np.stack([u, v], -1)
        return cache.rays, cache.grids["full_uv"]
    if s not in cache.grids:
        h, w = int(round(camera.height * s)), int(round(camera.width * s))
        u, v = np.meshgrid((np.arange(w) + 0.5) / s - 0.5, (np.arange(h) + 0.5) / s - 0.5)
        full = np.stack([u, v], -1)
        cache.grids[s] = (camera.unproject(full.reshape(-1, 2)).reshape(h, w, 3), full)
    return cache.grids[s]


def _sift(cache: _Cache, k: int, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    if k not in cache.keypoints:
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        kps, desc = cv2.SIFT_create(2000, contrastThreshold=0.02).detectAndCompute(grey, None)
        uv = np.array([kp.pt for kp in kps], np.float64).reshape(-1, 2)
        cache.keypoints[k] = (uv, desc if desc is not None else np.zeros((0, 128), np.float32))
    return cache.keypoints[k]


def refine_relative_pose(camera: Camera, cache: _Cache, a: int, b: int, T_b_a,
                         conf: RealPairConfig = RealPairConfig()):
    """T_b_a refined on SIFT matches of frames a (3D from its colour depth) and b (see the
    module doc); None when too few matches agree or the change is too large."""
    import cv2

    from cloudvision_vps.geometry import Pose

    key = (a, b)
    if key in cache.poses:
        return cache.poses[key]
    (rgb_a, depth_a), (rgb_b, _) = cache.frames[a], cache.frames[b]
    uv_a, desc_a = _sift(cache, a, rgb_a)
    uv_b, desc_b = _sift(cache, b, rgb_b)
    result = None
    if len(uv_a) >= conf.refine_min_inliers and len(uv_b) >= conf.refine_min_inliers:
        knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(desc_a, desc_b, k=2)
        m = np.array([(p[0].queryIdx, p[0].trainIdx) for p in knn
                      if len(p) == 2 and p[0].distance < 0.8 * p[1].distance], np.int64).reshape(-1, 2)
        ij = np.round(uv_a[m[:, 0]]).astype(np.int64)
        z = depth_a[ij[:, 1], ij[:, 0]].astype(np.float64)
        m, ij, z = m[z > 0], ij[z > 0], z[z > 0]
        points = cache.rays[ij[:, 1], ij[:, 0]] * z[:, None]
        target = uv_b[m[:, 1]]
        rays_b = camera.unproject(target)
        T = T_b_a
        n_in = 0
        for gate in conf.refine_gate_px:
            proj, ok = camera.project(T.transform(points))
            inl = ok & (np.linalg.norm(np.nan_to_num(proj, nan=1e9) - target, axis=1) < gate)
            n_in = int(inl.sum())
            if n_in < conf.refine_min_inliers:
                break
            rvec, _ = cv2.Rodrigues(T.R)
            rvec, tvec = cv2.solvePnPRefineLM(
                points[inl].reshape(-1, 1, 3), (rays_b[inl, :2] / rays_b[inl, 2:]).reshape(-1, 1, 2),
                np.eye(3), None, rvec.copy(), T.t.reshape(3, 1).copy())
            T = Pose.from_Rt(cv2.Rodrigues(rvec)[0], tvec.ravel())
        if n_in >= conf.refine_min_inliers:
            d = T @ T_b_a.inverse()
            angle = float(rotation_angle_deg(np.eye(3), d.R))
            if np.linalg.norm(d.t) <= conf.refine_max_change[0] and angle <= conf.refine_max_change[1]:
                result = T
    cache.poses[key] = result
    return result


def real_pairs(data: RealFrames, num_pairs: int, seed: int,
               conf: RealPairConfig = RealPairConfig(),
               frame_range: tuple[int, int] | None = None) -> list[Pair]:
    """``num_pairs`` cropped pairs of frames (k, k + gap) within ``frame_range`` (indices into
    ``data``, default all), either order in time, deterministic for ``seed``. Frames are read
    in time order with a small cache, so memory stays at a few dozen frames."""
    lo, hi = frame_range or (0, len(data))
    if hi - lo <= conf.gap[0]:
        raise ValueError(f"real pairs: {hi - lo} frames, need more than the gap {conf.gap[0]}")
    rng = np.random.default_rng(seed)
    starts = np.sort(rng.integers(lo, hi - conf.gap[0], size=num_pairs))
    pairs: list[Pair] = []
    cache = _cache(data)
    for k in starts:
        for old in [i for i in cache.frames if i < k]:
            del cache.frames[old]
            cache.keypoints.pop(old, None)
        for _ in range(conf.max_tries):
            b = int(min(k + rng.integers(conf.gap[0], conf.gap[1] + 1), hi - 1))
            a_idx, b_idx = (b, int(k)) if rng.random() < 0.5 else (int(k), b)
            pair = crop_pair(data, a_idx, b_idx, rng, conf, cache)
            if pair is not None and pair.valid.mean() >= conf.min_valid:
                pairs.append(pair)
                break
        else:
            logger.info("real pairs: no valid pair from frame %d in %d draws", k, conf.max_tries)
    if len(pairs) < num_pairs:
        logger.warning("real pairs: %d of %d pairs", len(pairs), num_pairs)
    logger.info("%s: %d real pairs from frames %d..%d", data.source, len(pairs), lo, hi - 1)
    return pairs


def photometric_error(pair: Pair) -> float:
    """Median |grey_A - grey_B(uv_b)| over the valid pixels with image gradient (0..255):
    a check of the correspondences (wrong geometry or poses make it grow)."""
    import cv2

    ga = cv2.cvtColor(pair.rgb_a, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gb = cv2.cvtColor(pair.rgb_b, cv2.COLOR_RGB2GRAY).astype(np.float32)
    warped = cv2.remap(gb, pair.uv_b[..., 0], pair.uv_b[..., 1], cv2.INTER_LINEAR)
    grad = np.hypot(cv2.Sobel(ga, cv2.CV_32F, 1, 0), cv2.Sobel(ga, cv2.CV_32F, 0, 1))
    sel = pair.valid & (grad > np.quantile(grad, 0.5))
    if not sel.any():
        return float("nan")
    return float(np.median(np.abs(ga[sel] - warped[sel])))


def held_out_real_pairs(folder: str | Path, num_pairs: int = 12, seed: int = 7,
                        holdout_frames: int = 40, camera_spec: str = TUM_FR1_CAMERA,
                        gap: tuple[int, int] = (3, 20), scale: float = 0.75) -> list[Pair]:
    """Full-view pairs among the last ``holdout_frames`` map frames, the ones
    :func:`cloudvision_vps.models.train.train_cnn_real` keeps out of training, resized by
    ``scale`` (0.75: 480 x 360, the size the engine runs the dense net at)."""
    data = tum_map_frames(folder, camera_spec)
    h, w = int(round(data.camera.height * scale)), int(round(data.camera.width * scale))
    conf = RealPairConfig(crop_hw=(h, w), gap=gap, crop_jitter_px=0.0, min_valid=0.2,
                          scales=(scale,), scale_ratio=(1.0, 1.0))
    return real_pairs(data, num_pairs, seed, conf, (len(data) - holdout_frames, len(data)))
