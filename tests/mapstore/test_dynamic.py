"""Moving objects out of LiDAR maps (mapstore/build/dynamic.py) on a small analytic scene:
a room of boxes, a VLP-16-like scanner driving through it, a box moving WITH the scanner
(beside it, never seen through while it is there), one ahead of it and one crossing."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Pose
from cloudvision_vps.mapstore.build.dynamic import (DynamicOptions, RangeImage, filter_covisibility,
                                                    find_dynamic, remove_dynamic)
from cloudvision_vps.mapstore.build.voxel import voxel_downsample

pytest.importorskip("open3d")
pytest.importorskip("scipy")

VOXEL = 0.05
N_SCANS = 30
# static boxes (lo, hi): floor, ceiling, four walls, a crate, a cabinet
STATIC = [((-7, -3.5, -0.1), (7, 3.5, 0.0)), ((-7, -3.5, 3.0), (7, 3.5, 3.1)),
          ((-7, -3.6, 0), (7, -3.5, 3)), ((-7, 3.5, 0), (7, 3.6, 3)),
          ((-7.1, -3.5, 0), (-7, 3.5, 3)), ((7, -3.5, 0), (7.1, 3.5, 3)),
          ((1.5, 2.0, 0), (2.5, 3.0, 1.0)), ((-3.0, -3.5, 0), (-2.2, -3.0, 1.8))]


def _sensor(i: int) -> np.ndarray:
    return np.array([-4.5 + 0.3 * i, 0.0, 0.9])


def _movers(i: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes at scan i: beside the scanner (moves with it), ahead of it, crossing at x = 4.5."""
    s = _sensor(i)
    beside = (s + [-0.5, 0.7, -0.9], s + [0.5, 1.3, 0.3])
    ahead = (s + [2.2, -0.3, -0.75], s + [3.0, 0.3, 0.5])
    y = -3.0 + 6.0 * i / (N_SCANS - 1)
    cross = (np.array([4.3, y - 0.25, 0.0]), np.array([4.7, y + 0.25, 1.7]))
    return [beside, ahead, cross]


def _directions(beams: int = 16, az_step_deg: float = 0.8) -> np.ndarray:
    el = np.deg2rad(np.linspace(-15, 15, beams))
    az = np.deg2rad(np.arange(0, 360, az_step_deg))
    A, E = np.meshgrid(az, el, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)


def _cast(o: np.ndarray, d: np.ndarray, boxes) -> tuple[np.ndarray, np.ndarray]:
    """Slab test: -> (nearest hit distance (N,), box index (N,)) for rays from o."""
    lo = np.array([b[0] for b in boxes], float)[None]
    hi = np.array([b[1] for b in boxes], float)[None]
    inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)[:, None, :]
    t1, t2 = (lo - o) * inv, (hi - o) * inv
    tn = np.minimum(t1, t2).max(-1)
    tf = np.maximum(t1, t2).min(-1)
    t = np.where((tn <= tf) & (tn > 0), tn, np.inf)
    k = np.argmin(t, 1)
    return t[np.arange(len(d)), k], k


def _scans(with_movers: bool = True, noise: float = 0.01):
    """-> (scans in the sensor frame, T_world_lidar, per-scan dynamic flags)."""
    rng = np.random.default_rng(0)
    d = _directions()
    scans, poses, flags = [], [], []
    for i in range(N_SCANS):
        boxes = STATIC + (_movers(i) if with_movers else [])
        o = _sensor(i)
        t, k = _cast(o, d, boxes)
        ok = np.isfinite(t)
        r = t[ok] + rng.normal(0, noise, ok.sum())
        scans.append(d[ok] * r[:, None])
        poses.append(Pose(np.eye(3), o))
        flags.append(k[ok] >= len(STATIC))
    return scans, poses, flags


def _map(scans, poses, flags):
    pts = np.concatenate([T.transform(s) for s, T in zip(scans, poses)])
    c, _, frac = voxel_downsample(pts, VOXEL, values=np.concatenate(flags).astype(float))
    return c, frac >= 0.5


@pytest.fixture(scope="module")
def moving():
    scans, poses, flags = _scans()
    pts, dyn_true = _map(scans, poses, flags)
    dyn, stats = find_dynamic(pts, [lambda s=s: s for s in scans], poses, VOXEL)
    return scans, poses, pts, dyn_true, dyn, stats


def test_removes_moving_objects_and_keeps_the_room(moving):
    scans, poses, pts, dyn_true, dyn, stats = moving
    assert 0.05 < dyn_true.mean() < 0.5                      # the trails are a real part of the map
    removed = dyn[dyn_true].mean()
    kept = (~dyn[~dyn_true]).mean()
    assert removed >= 0.9, removed
    assert kept >= 0.98, kept
    assert stats["dynamic_removed"] == int(dyn.sum()) and stats["scans_used"] == N_SCANS
    # the mover beside the scanner, whose trail no scan sees through while it is there
    beside = (np.abs(pts[:, 1] - 1.0) < 0.3) & (pts[:, 2] > 0.1) & (pts[:, 2] < 1.2) & dyn_true
    assert beside.sum() > 200 and dyn[beside].mean() >= 0.9
    # the floor the scanner sees at grazing angles stays
    floor = (np.abs(pts[:, 2]) < 0.03) & ~dyn_true
    assert (~dyn[floor]).mean() >= 0.99


def test_static_scene_keeps_everything():
    scans, poses, flags = _scans(with_movers=False)
    pts, _ = _map(scans, poses, flags)
    dyn, _ = find_dynamic(pts, [lambda s=s: s for s in scans], poses, VOXEL)
    assert dyn.mean() <= 0.005


def test_deterministic_and_raw_maps(moving):
    scans, poses, pts, _, dyn, _ = moving
    loads = [lambda s=s: s for s in scans]
    again, _ = find_dynamic(pts, loads, poses, VOXEL)
    assert np.array_equal(again, dyn)

    class Scan:
        def __init__(self, s):
            self.s = s

        def load(self):
            return self.s, None
    # a raw map (every return) is judged voxel by voxel
    raw = np.concatenate([T.transform(s) for s, T in zip(scans[::6], poses[::6])])
    keep, st = remove_dynamic(raw, [Scan(s) for s in scans], poses, VOXEL)
    assert keep.shape == (len(raw),) and st["points_in"] == len(raw) and st["tested_voxels"] < len(raw)
    assert 0.05 < (~keep).mean() < 0.6


def test_range_image_candidates_bracket_the_direction():
    d = _directions(beams=4, az_step_deg=10)
    img = RangeImage(d * 5.0, 10, 0.5)
    el = np.deg2rad(2.0)                                   # between the beams at -5 and +5 deg
    q = np.array([[np.cos(el), 0, np.sin(el)]])
    inside, lo, hi = img.candidates(q)
    assert inside[0]
    assert np.isclose(np.rad2deg(np.arcsin(img.d[lo[0], 2])), -5, atol=0.1)
    assert np.isclose(np.rad2deg(np.arcsin(img.d[hi[0], 2])), 5, atol=0.1)
    inside, _, _ = img.candidates(np.array([[0, 0, 1.0]]))   # straight up: outside the FOV
    assert not inside[0]


def test_covisibility_drops_points_hidden_behind_a_mover(moving):
    scans, poses, pts, _, dyn, _ = moving
    static = pts[~dyn]
    k = 10
    o = _sensor(k)
    # map points behind the box ahead of the scanner at scan k: every one of them "visible"
    v = static - o
    t, box = _cast(o, v / np.linalg.norm(v, axis=1, keepdims=True), STATIC + _movers(k))
    dist = np.linalg.norm(v, axis=1)
    in_fov = np.abs(np.rad2deg(np.arcsin(v[:, 2] / dist))) < 14.0
    hidden = (box >= len(STATIC)) & (t < dist - 0.2)
    behind = (box == len(STATIC) + 1) & hidden & in_fov
    assert behind.sum() > 100
    vis = np.arange(len(static), dtype=np.int32)

    class Scan:
        def load(self):
            return scans[k], None
    indptr, indices, dropped = filter_covisibility(np.array([0, len(vis)]), vis, static, [Scan()],
                                                   [poses[k]], VOXEL, DynamicOptions())
    left = set(indices.tolist())
    assert dropped == len(vis) - len(indices) and indptr[-1] == len(indices)
    hidden_kept = np.mean([i in left for i in np.flatnonzero(behind)])
    assert hidden_kept < 0.2, hidden_kept
    # points in plain view stay
    free = ~hidden & in_fov & (dist < 6)
    assert np.mean([i in left for i in np.flatnonzero(free)]) > 0.9


def test_build_map_on_the_moving_world(tmp_path):
    """The pipeline hook on a tiny small-moving world, scored against its labels."""
    pytest.importorskip("cv2")
    from cloudvision_vps.mapstore.build import BuildOptions, build_map
    from cloudvision_vps.mapstore.readers import read_recording
    from cloudvision_vps.world import generate_world
    from cloudvision_vps.world.labels import map_labels, removal_scores

    w = generate_world("small-moving", tmp_path / "w", seed=1, scout_frames=16, robot_frames=2,
                       image_scale=0.1)
    rec = read_recording(w / "scout", "kitti")
    off = build_map(rec, BuildOptions(remove_dynamic=False, every=4, pose_check=False))
    on = build_map(rec, BuildOptions(every=4, pose_check=False))
    assert "dynamic" not in off.metadata and on.metadata["build"]["remove_dynamic"] is True
    d = on.metadata["dynamic"]
    assert d["points_in"] == off.num_points and on.num_points == off.num_points - d["dynamic_removed"]
    view = lambda p: np.ascontiguousarray(p).view([("", p.dtype)] * 3).ravel()  # noqa: E731
    kept = np.isin(view(off.points), view(on.points))
    s = removal_scores(map_labels(w, off.points, 0.05), kept)
    assert s["dynamic"] > 1000
    # 1.6 s of the 7.2 s loop: less evidence than a whole run (72 frames: 96.7 % / 99.7 %)
    assert s["dynamic_removed_pct"] >= 80 and s["static_kept_pct"] >= 98, s
    on.validate()
    # the trails no longer hide the static points behind them; the movers at each image's
    # own time still do (covis_dropped)
    assert d["covis_dropped"] > 0
