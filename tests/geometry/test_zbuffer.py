"""The one z-buffer (cloudvision_vps.geometry.zbuffer): nearest depth per cell, splats, hole
filling, the front point of each cell, and the projection test."""
import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose
from cloudvision_vps.geometry.zbuffer import (
    ZBuffer, min_filter, nearest_points, project_points, zbuffer,
)

CAM = Camera.pinhole(8, 6, 10.0, 10.0, 3.5, 2.5)


def test_nearest_depth_per_cell_and_cell_rule():
    uv = np.array([[0.0, 0.0], [0.4, 0.4], [1.49, 0.0], [1.5, 0.0], [7.4, 5.4]])
    z = np.array([3.0, 2.0, 5.0, 4.0, 1.0])
    zb = zbuffer(uv, z, (8, 6), cell=2.0)
    assert zb.depth.shape == (3, 4) and zb.depth.dtype == np.float64
    # cell x = floor((u + 0.5) / 2): u = 1.49 -> 0, u = 1.5 -> 1
    assert zb.depth[0, 0] == 2.0 and zb.depth[0, 1] == 4.0 and zb.depth[2, 3] == 1.0
    assert np.isinf(zb.depth).sum() == 12 - 3
    assert zb.lookup(np.array([[0.9, 0.9], [6.9, 4.9]])).tolist() == [2.0, 1.0]
    assert zbuffer(uv, z.astype(np.float32), (8, 6)).depth.dtype == np.float32


def test_splat_radius_per_point_and_min_filter():
    uv = np.array([[3.0, 3.0], [0.0, 0.0]])
    zb = zbuffer(uv, np.array([1.0, 9.0]), (8, 6), radius=np.array([1, 0]))
    assert np.isinf(zb.depth).sum() == 48 - 9 - 1
    assert (zb.depth[2:5, 2:5] == 1.0).all() and zb.depth[0, 0] == 9.0
    a = np.random.default_rng(0).uniform(0, 1, (7, 9))
    brute = np.array([[a[max(0, i - 2):i + 3, max(0, j - 2):j + 3].min() for j in range(9)]
                      for i in range(7)])
    assert np.array_equal(min_filter(a, 2), brute)


def test_filled_takes_the_nearest_neighbour_only_in_holes():
    d = np.full((3, 3), np.inf)
    d[0, 0], d[2, 2] = 5.0, 2.0
    f = ZBuffer(d, 1.0).filled(1).depth
    assert f[0, 0] == 5.0 and f[2, 2] == 2.0 and f[1, 1] == 2.0 and f[0, 1] == 5.0
    assert np.isinf(f[0, 2]) and np.isinf(f[2, 0])


def test_nearest_points_first_of_equal_depths():
    uv = np.array([[1.0, 1.0], [1.2, 1.1], [1.1, 0.9], [5.0, 5.0]])
    z = np.array([2.0, 1.0, 1.0, 3.0])
    zb = zbuffer(uv, z, (8, 6))
    cells, idx = nearest_points(zb.cells(uv), z, zb)
    assert idx.tolist() == [1, 3] and cells.tolist() == sorted(zb.cells(uv[[1, 3]]).tolist())


def test_project_points_margin_and_min_depth():
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.36, 0.0, 1.0], [0.0, 0.0, 5e-4]])
    uv, z, ok = project_points(pts, CAM, Pose.identity())
    assert ok.tolist() == [True, False, True, True] and z.tolist() == [1.0, -1.0, 1.0, 5e-4]
    assert project_points(pts, CAM, Pose.identity(), margin=0.5)[2].tolist() == [True, False, False, True]
    assert project_points(pts, CAM, Pose.identity(), min_depth=1e-3)[2].tolist() == [True, False, True, False]


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        zbuffer(np.zeros((3, 3)), np.zeros(3), (8, 6))
    with pytest.raises(ValueError, match="cell"):
        zbuffer(np.zeros((3, 2)), np.zeros(3), (8, 6), cell=0)
