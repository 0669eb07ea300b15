"""The engine rows (ours / sfm) through the runner, on the plane world."""
from __future__ import annotations

import numpy as np
import pytest

import eval_plane as P
from cloudvision_vps.evaluation.queries import Query, QuerySet
from cloudvision_vps.evaluation.runner import EvalOptions, evaluate

pytest.importorskip("cloudvision_vps.server.engine")


def test_engine_rows_on_plane(tmp_path):
    import cv2

    m, tex = P.make_map()
    queries = []
    for k, name in enumerate(["q0.png", "blank.png"]):
        img = P.render(tex, P.QUERY_POSE) if k == 0 else np.zeros((P.H, P.W, 3), np.uint8)
        cv2.imwrite(str(tmp_path / name), img[:, :, ::-1])
        queries.append(Query(name, tmp_path / name, P.CAMERA, P.QUERY_POSE))
    rows = evaluate(["sfm", "ours"], QuerySet(queries, str(tmp_path), "robot"), {"lidar": m},
                    EvalOptions(engine_options={"num_threads": 1}))
    assert [r.key for r in rows] == ["ours", "sfm"]
    for r in rows:
        good, blank = r.records
        assert good.T_map_cam_est is not None and good.errors[0] < 0.01, good.info
        assert good.top1 in {im.name for im in m.images} and good.top1_correct
        assert blank.T_map_cam_est is None and blank.info["status"] == "not_localized"
        s = r.summary()
        assert s["n"] == 2 and s["failed"] == 1 and s["recall"]["5cm_2deg"] == 0.5
    assert rows[0].map_points == m.num_points and rows[1].map_points < m.num_points
