"""PnP hypotheses: references spread around distinct retrieved places, pose clustering."""
from __future__ import annotations

import numpy as np

from cloudvision_vps.geometry import Pose
from cloudvision_vps.server.engine.hypotheses import PnPCandidate, cluster_poses, spread_references


def _corridor(n: int, step: float, x0: float = 0.0) -> list[Pose]:
    """Cameras along +x every ``step`` m, all looking along +x (optical axis = map x)."""
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return [Pose(R, np.array([x0 + step * k, 0.0, 1.0])) for k in range(n)]


def test_spread_references_are_spaced_and_exclude_the_retrieved():
    db = _corridor(40, 0.1)                 # 4 m of corridor, one image every 10 cm
    out = spread_references(db, [20, 21], seeds=2, radius_m=1.0, max_angle_deg=30,
                            step_m=0.3, limit=10)
    assert out and not set(out) & {20, 21}
    xs = np.array([db[i].t[0] for i in out])
    every = np.concatenate([xs, [2.0, 2.1]])
    gaps = np.abs(xs[:, None] - every[None, :])[~np.eye(len(xs), len(every), dtype=bool)]
    assert gaps.min() >= 0.3 - 1e-9
    assert np.all(np.abs(xs - 2.05) <= 1.0 + 0.05 + 1e-9)


def test_spread_references_give_every_distinct_place_neighbours():
    """Retrieval split between two look-alike places 10 m apart: both get neighbours."""
    db = _corridor(20, 0.1) + _corridor(20, 0.1, x0=10.0)
    out = spread_references(db, [5, 6, 25], seeds=2, radius_m=1.0, max_angle_deg=30,
                            step_m=0.3, limit=6)
    xs = [db[i].t[0] for i in out]
    assert any(x < 5 for x in xs) and any(x > 5 for x in xs)
    assert spread_references(db, [5], 2, 1.0, 30, 0.3, limit=0) == []


def test_cluster_poses_merges_agreeing_and_ranks_by_inliers():
    base = _corridor(1, 1.0)[0].inverse()   # T_cam_map
    shifted = Pose(np.eye(3), np.array([0.0, 0.0, 1.0])) @ base    # 1 m along the view
    near = Pose.exp(np.array([0.01, 0.0, 0.0, 0.0, 0.002, 0.0])) @ base
    cands = [PnPCandidate(0, base, 30), PnPCandidate(1, near, 40), PnPCandidate(2, shifted, 35)]
    out = cluster_poses(cands, agree_m=0.1, agree_deg=2.0)
    assert [c.reference for c in out] == [1, 2]
    assert [c.votes for c in out] == [2, 1] and out[0].num_inliers == 40


def test_pan_angles_and_panned_pose():
    from cloudvision_vps.server.engine.hypotheses import pan_angles as _pan_angles, panned as _panned

    assert _pan_angles(15.0, 7.5) == [0.0, 7.5, -7.5, 15.0, -15.0]
    assert _pan_angles(0.0, 7.5) == [0.0]
    T_map_cam = _corridor(1, 1.0)[0]
    assert np.allclose(_panned(T_map_cam, 0.0).inverse().matrix(), T_map_cam.matrix())
    turned = _panned(T_map_cam, 90.0).inverse()         # T_map_cam of the turned camera
    assert np.allclose(turned.t, T_map_cam.t)
    assert np.allclose(turned.R[:, 2], T_map_cam.R[:, 0], atol=1e-12)   # axis -> old x (right)
    assert np.allclose(turned.R[:, 1], T_map_cam.R[:, 1], atol=1e-12)   # about its own y
