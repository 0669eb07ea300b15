"""Building blocks: voxel grid, flying-pixel filter, co-visibility against ray-cast truth,
database selection."""
from __future__ import annotations


import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.mapstore.build.covis import covisibility, visible_points
from cloudvision_vps.mapstore.build.depth import depth_to_points, flying_pixel_mask
from cloudvision_vps.mapstore.build.select import parse_frame_range, select_by_motion, select_from_list
from cloudvision_vps.mapstore.build.voxel import voxel_downsample

from synth import Room, trajectory


def test_voxel_downsample_means_and_associativity():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 2, (5000, 3))
    c, n, v = voxel_downsample(p, 0.5, values=p[:, 0])
    assert len(c) == 64 and n.sum() == 5000
    key = np.floor(p / 0.5).astype(int)
    sel = np.all(key == [1, 2, 3], axis=1)
    j = np.flatnonzero(np.all(np.floor(c / 0.5).astype(int) == [1, 2, 3], axis=1))[0]
    assert np.allclose(c[j], p[sel].mean(0)) and np.isclose(v[j], p[sel, 0].mean())
    # chunks then union == all at once (weights carry the counts)
    c1, n1, _ = voxel_downsample(p[:2000], 0.5)
    c2, n2, _ = voxel_downsample(p[2000:], 0.5)
    cu, nu, _ = voxel_downsample(np.vstack([c1, c2]), 0.5, np.concatenate([n1, n2]))
    order = lambda a: a[np.lexsort(a.T)]  # noqa: E731
    assert np.allclose(order(cu), order(c)) and nu.sum() == 5000
    with pytest.raises(ValueError, match="voxel size must be > 0"):
        voxel_downsample(p, 0)
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        voxel_downsample(p[:, :2], 0.1)


def test_flying_pixel_filter_drops_edge_pixels():
    d = np.full((20, 20), 2.0, np.float32)
    d[:, 10:] = 4.0
    d[:, 10] = 3.0  # a flying pixel column between foreground and background
    d[5, 5] = 0.0  # invalid
    keep = flying_pixel_mask(d, 0.02)
    assert not keep[:, 9:12].any() and not keep[5, 5] and not keep[4:7, 4:7].any()
    assert keep[:, :8][~np.isin(np.arange(20), [4, 5, 6])].all() and keep[1:-1, 13:].all()
    cam = Camera.pinhole(20, 20, 20, 20, 9.5, 9.5)
    pts, uv = depth_to_points(d, cam, 0.02)
    assert pts.dtype == np.float32 and np.allclose(pts[:, 2], d[uv[:, 1], uv[:, 0]])
    assert not np.any(np.isclose(pts[:, 2], 3.0))
    pts_all, _ = depth_to_points(d, cam, None)
    assert len(pts_all) == 399
    with pytest.raises(ValueError, match="depth is 20x20 but its camera is 30x20"):
        depth_to_points(d, Camera.pinhole(30, 20, 20, 20, 9.5, 9.5))


def _truth(room: Room, points: np.ndarray, cam: Camera, T: Pose, tol: float = 0.03) -> np.ndarray:
    """Ray-cast truth: in the image, and the ray from the camera centre to the point hits
    nothing more than ``tol`` before it."""
    pc = T.inverse().transform(points)
    _, ok = cam.project(pc)
    d = points - T.t
    rng = np.linalg.norm(d, axis=1)
    hit = room.cast(T.t, (d / rng[:, None]).astype(np.float32))
    return ok & (hit > rng - tol)


def test_covisibility_precision_recall_against_ray_casting():
    room = Room()
    pts = np.asarray(room.mesh.sample_points_uniformly(150_000).points, np.float32)
    pts, _, _ = voxel_downsample(pts, 0.05)
    pts = pts.astype(np.float32)
    cam = Camera.pinhole(320, 240, 240, 240, 159.5, 119.5)
    poses = trajectory(8)
    indptr, indices = covisibility(pts, [cam] * 8, poses, max_range=30.0)
    tp = fp = fn = 0
    for i, T in enumerate(poses):
        est = np.zeros(len(pts), bool)
        est[indices[indptr[i]:indptr[i + 1]]] = True
        true = _truth(room, pts, cam, T)
        tp += np.sum(est & true)
        fp += np.sum(est & ~true)
        fn += np.sum(~est & true)
    precision, recall = tp / (tp + fp), tp / (tp + fn)
    assert precision >= 0.95 and recall >= 0.90, (precision, recall)
    # the pillar hides the wall behind it: no occlusion test, worse precision
    indptr0, indices0 = covisibility(pts, [cam] * 8, poses, max_range=30.0, abs_tol=np.inf)
    assert indptr0[-1] > 1.2 * indptr[-1]


def test_covisibility_edge_cases():
    cam = Camera.pinhole(40, 30, 30, 30, 19.5, 14.5)
    pts = np.array([[0, 0, 5], [0, 0, -5], [100, 0, 5], [0, 0, 10], [0, 0, 50]], np.float32)
    ids = visible_points(pts, cam, Pose.identity(), max_range=20)
    assert ids.tolist() == [0]  # behind, outside, occluded, too far
    assert visible_points(np.zeros((0, 3), np.float32), cam, Pose.identity()).size == 0
    indptr, indices = covisibility(pts, [], [])
    assert indptr.tolist() == [0] and indices.dtype == np.int32


def test_database_selection(tmp_path):
    assert parse_frame_range("2:5", 10) == [2, 3, 4]
    assert parse_frame_range("::3", 7) == [0, 3, 6]
    with pytest.raises(ValueError, match="selects no frames"):
        parse_frame_range("8:2", 10)
    with pytest.raises(ValueError, match="A:B"):
        parse_frame_range("3", 10)
    poses = [Pose(np.eye(3), [0.1 * i, 0, 0]) for i in range(10)]
    assert select_by_motion(poses, min_dist=0.25) == [0, 3, 6, 9]
    (tmp_path / "db.txt").write_text("# database\nb.png\n3\n")
    assert select_from_list(tmp_path / "db.txt", ["a.png", "b.png", "c.png", "d.png"]) == [1, 3]
    (tmp_path / "db.txt").write_text("zz.png\n")
    with pytest.raises(ValueError, match=r"db.txt:1: 'zz.png' is not a frame"):
        select_from_list(tmp_path / "db.txt", ["a.png"])


def test_statistical_outlier_removal():
    from cloudvision_vps.mapstore.build.voxel import remove_statistical_outliers

    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(0, 1, (2000, 2)), np.zeros(2000)]
    stray = rng.uniform(-3, 3, (20, 3)) + [0, 0, 5]
    keep = remove_statistical_outliers(np.vstack([plane, stray]))
    assert np.sum(keep >= 2000) == 0 and np.sum(keep < 2000) > 1900


def test_depth_poses_interpolate_at_the_depth_stamp():
    from cloudvision_vps.geometry import so3_exp
    from cloudvision_vps.mapstore.build.poses import MAX_DEPTH_OFFSET_S, depth_poses
    from cloudvision_vps.mapstore.readers.recording import DepthFrame, Frame, Recording

    cam = Camera.pinhole(8, 6, 5.0, 5.0, 3.5, 2.5)
    T = [Pose(so3_exp(np.array([0, 0, np.radians(10.0 * i)])), [1.0 * i, 0, 0]) for i in range(4)]
    T_cam_depth = Pose(np.eye(3), [0.05, 0, 0])
    stamps = [0.02, 0.0, -MAX_DEPTH_OFFSET_S - 0.01, 0.01]  # depth after colour, per frame

    def frames(with_stamps: bool):
        return [Frame(f"{i}.png", cam, bytes, T_world_cam=T[i], timestamp=0.1 * i if with_stamps else None,
                      depth=DepthFrame(np.zeros, cam, T_cam_depth,
                                       timestamp=0.1 * i + stamps[i] if with_stamps else None))
                for i in range(4)]

    rec = Recording(frames(True), "mem", "depth")
    for a, b in zip(depth_poses(rec, T), T):  # the default: the colour image's pose
        assert (a @ T_cam_depth.inverse()).distance(b)[0] < 1e-12
    out = depth_poses(rec, T, 0.0)
    # frame 0: 20 % of the way to frame 1 (0.2 m, 2 deg), then through T_cam_depth
    _, dr = out[0].distance(T[0])
    assert np.allclose((out[0] @ T_cam_depth.inverse()).t, [0.2, 0, 0], atol=1e-9)
    assert dr == pytest.approx(2.0, abs=1e-6)
    # the same stamp, too far off (a pairing not to trust), after the last colour stamp: kept
    for i in (1, 2, 3):
        assert (out[i] @ T_cam_depth.inverse()).distance(T[i])[0] < 1e-12
    # no time stamps: the colour image's pose
    for a, b in zip(depth_poses(Recording(frames(False), "mem", "depth"), T, 0.0), T):
        assert (a @ T_cam_depth.inverse()).distance(b)[0] < 1e-12
