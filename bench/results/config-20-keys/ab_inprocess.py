"""Old engine (782e14d, 42 keys) against today's (20 keys) in one process, on the synthetic room
of tests/engine with queries 5 cm / 2 deg to 1 m / 45 deg off the database views, under six
option sets (default, the two presets, no keypoints, two narrow retrievals that make the
pooled, spread and deep PnP run): the prepared maps, and every query's details (the starts
tried, supports, keypoint inliers, LM), status, message, confidence, pose and covariance must
be equal. The old engine as a package beside the repository:

    mkdir -p OLD/oldengine && for f in $(git ls-tree --name-only 782e14d server/engine/ | grep '\\.py$'); do
        git show 782e14d:$f > OLD/oldengine/$(basename $f); done
    ln -s "$PWD/server/engine/weights" OLD/oldengine/weights
    .venv/bin/python bench/results/config-20-keys/ab_inprocess.py OLD 16
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

OPTIONS = [None, {"preset": "wide_baseline"}, {"preset": "fast"}, {"use_sparse_init": False},
           {"num_references": 3, "deep_references": 24, "pnp_spread_max": 12},
           {"num_references": 2, "max_hypotheses": 12, "deep_references": 20}]
OFFSETS = [(0.05, 2.0), (0.3, 20.0), (0.6, 30.0), (1.0, 45.0)]  # metres, degrees


def _same(a, b) -> bool:
    da = {k: v for k, v in a.details.items() if k != "cpu_ms"}
    db = {k: v for k, v in b.details.items() if k != "cpu_ms"}
    return (a.status == b.status and a.message == b.message and a.confidence == b.confidence
            and json.dumps(da, default=str) == json.dumps(db, default=str)
            and (a.T_map_cam is None) == (b.T_map_cam is None)
            and (a.T_map_cam is None or np.array_equal(a.T_map_cam.matrix(), b.T_map_cam.matrix()))
            and (a.covariance is None or np.array_equal(a.covariance, b.covariance)))


def main() -> int:
    old_root, n_queries = sys.argv[1], int(sys.argv[2])
    sys.path[:0] = [old_root, str(Path(__file__).resolve().parents[3] / "tests" / "engine")]
    import oldengine
    from synthetic import RoomScene, make_map, orbit_poses, perturb

    from cloudvision_vps.geometry import Camera
    from cloudvision_vps.server import engine as newengine
    from cloudvision_vps.server.engine import hypotheses

    ran: dict[str, int] = {}
    for cls in (hypotheses.PooledPnP, hypotheses.SpreadPnP, hypotheses.DeepPnP):
        def batches(self, _orig=cls.batches, _name=cls.__name__):
            ran[_name] = ran.get(_name, 0) + 1
            yield from _orig(self)
        cls.batches = batches

    cam = Camera.pinhole(240, 180, 180.0, 180.0, 119.5, 89.5)
    scene, db = RoomScene(3), orbit_poses(24)
    m = make_map(scene, cam, db, spacing=0.04)
    rng = np.random.default_rng(7)
    queries = []
    for k in range(n_queries):
        T = perturb(db[(5 * k) % len(db)], *OFFSETS[k % len(OFFSETS)], rng)
        queries.append(scene.render(cam, T)[0])
    old = oldengine.Localizer.from_config(oldengine.EngineConfig(num_threads=1))
    new = newengine.Localizer.from_config(newengine.EngineConfig(num_threads=1))
    pm_old, pm_new = old.prepare_map(m), new.prepare_map(m)
    maps_same = pm_old.info == pm_new.info and all(
        np.array_equal(getattr(pm_old, a), getattr(pm_new, a))
        for a in ("points", "descriptors", "ref_point_ids", "ref_conf", "kp_xyz", "kp_desc"))
    n = same = 0
    for opts in OPTIONS:
        for img in queries:
            a = old.localize(pm_old, img, cam, options=opts)
            b = new.localize(pm_new, img, cam, options=opts)
            n, same = n + 1, same + _same(a, b)
    sys.stdout.write(f"prepared maps equal: {maps_same}; {same}/{n} queries identical; "
                     f"sources run (new engine): {ran}\n")
    return 0 if maps_same and same == n else 1


if __name__ == "__main__":
    sys.exit(main())
