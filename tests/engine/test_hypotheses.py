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


class _FakePnP:
    """``PnPStarts`` stand-in: each reference's PnP gives the starts listed for it."""

    def __init__(self, per_ref: dict):
        self.per_ref, self.made, self.confirmations = per_ref, [], 0

    def __call__(self, groups):
        new = list(self.per_ref.get(groups[0][0], []))
        self.made += new
        return new


def _run(source, settles: bool = True) -> list[str]:
    """Drive a source as ``pipeline.Localizer._search`` does (``wanted``, next batch,
    ``admit``), each start aligned where it starts with score 0.8 (the first settles the
    search when ``settles``) -> the references aligned."""
    from types import SimpleNamespace

    search = SimpleNamespace(attempts=[], settled=False)
    batches, aligned = source.batches(), []
    while source.wanted(search):
        batch = next(batches, None)
        if batch is None:
            break
        for s in source.admit(batch, search):
            aligned.append(s.reference)
            search.attempts.append(SimpleNamespace(
                start=s, score=0.8, result=SimpleNamespace(T_cam_map=s.T_cam_map)))
            search.settled = settles
    return aligned


def test_a_settled_search_aligns_the_rivals_of_its_pose():
    """After the settling pose and its second start (MIN_HYPOTHESES), the rest of the
    references still run PnP: a start one corridor period away with as many inliers is
    aligned (the settled pose may be its alias); one with few inliers, or at the settled
    pose, is not; at most RIVAL_TRIES rivals."""
    from contextlib import nullcontext

    from cloudvision_vps.server.engine.hypotheses import RIVAL_TRIES, RetrievedPnP, Start

    db = _corridor(8, 1.0)                                     # one image every metre

    def start(k, inliers, name, dx=0.0):
        T = Pose(np.eye(3), np.array([dx, 0.0, 0.0])) @ db[k].inverse()
        return Start("pnp", T, name, inliers=inliers)

    per_ref = {0: [start(0, 100, "settles")], 1: [start(1, 20, "second")],
               2: [start(2, 10, "few inliers")], 3: [start(0, 100, "same place", dx=0.05)],
               **{k: [start(k, 60 + k, f"rival {k}")] for k in range(4, 8)}}
    source = RetrievedPnP(_FakePnP(per_ref), list(range(8)), st=None,
                          timer=lambda name: nullcontext())
    aligned = _run(source)
    rivals = [f"rival {k}" for k in range(4, 8)][:RIVAL_TRIES]
    assert aligned == ["settles", "second", *rivals]
    assert source.rivals == len(rivals) == RIVAL_TRIES < 4


def test_an_unsettled_search_aligns_every_new_start():
    """Nothing settles: every reference's start is aligned, and none counts as a rival."""
    from contextlib import nullcontext

    from cloudvision_vps.server.engine.hypotheses import RetrievedPnP, Start

    db = _corridor(3, 1.0)
    per_ref = {k: [Start("pnp", db[k].inverse(), f"{k}", inliers=5)] for k in range(3)}
    source = RetrievedPnP(_FakePnP(per_ref), [0, 1, 2], st=None, timer=lambda name: nullcontext())
    assert _run(source, settles=False) == ["0", "1", "2"] and source.rivals == 0
