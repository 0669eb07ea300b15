"""``cloudvision eval`` end to end on the plane world (rows that need no engine)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import eval_plane as P
from cloudvision_vps.cli.main import main
from cloudvision_vps.evaluation.runner import evaluate, parse_rows
from cloudvision_vps.evaluation.queries import read_robot_run
from cloudvision_vps.geometry import Pose, so3_exp


@pytest.fixture(scope="module")
def plane_world(tmp_path_factory):
    from cloudvision_vps.mapstore.format import write_map

    root = tmp_path_factory.mktemp("plane")
    m, tex = P.make_map()
    write_map(m, root / "map")
    robot = root / "robot"
    (robot / "images").mkdir(parents=True)
    (robot / "camera.json").write_text(json.dumps(P.CAMERA.to_dict()))
    lines = []
    for k in range(4):
        T = P.QUERY_POSE @ Pose(so3_exp([0.0, 0.01 * k, 0.0]), [0.02 * k, 0.0, 0.0])
        cv2.imwrite(str(robot / "images" / f"{k:06d}.png"), P.render(tex, T)[:, :, ::-1])
        lines.append(f"{k:06d}.png " + " ".join(f"{x:.9f}" for x in [*T.t, *T.quat_xyzw()]))
    # a query looking at nothing: must count as a failure, not be dropped
    cv2.imwrite(str(robot / "images" / "blank.png"), np.zeros((P.H, P.W, 3), np.uint8))
    lines.append("blank.png 0 0 0 0 0 0 1")
    (robot / "poses.txt").write_text("\n".join(lines) + "\n")
    return root


def test_eval_command(plane_world, tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["eval", "--map", str(plane_world / "map"), "--queries", str(plane_world / "robot"),
               "--rows", "sift,retrieval", "--retriever", "thumbnail", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| SIFT + PnP-RANSAC on the LiDAR map |" in printed and "| retrieval only |" in printed
    data = json.loads((out / "results.json").read_text())
    assert [r["key"] for r in data["rows"]] == ["retrieval", "sift"]  # table order
    sift = data["rows"][1]
    assert sift["summary"]["n"] == 5 and sift["summary"]["failed"] == 1
    assert sift["summary"]["recall"]["5cm_2deg"] == pytest.approx(0.8)
    ok = [q for q in sift["queries"] if q["status"] == "localized"]
    assert len(ok) == 4 and max(q["error_t_m"] for q in ok) < 0.01
    assert all("pnp" in q["info"]["timings_ms"] for q in sift["queries"])
    assert (out / "cdf.png").stat().st_size > 1000 and (out / "table.md").is_file()


def test_eval_json_prints_only_json(plane_world, tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["eval", "--map", str(plane_world / "map"), "--queries", str(plane_world / "robot"),
               "--rows", "retrieval", "--retriever", "thumbnail", "--out", str(out), "--json"])
    assert rc == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)  # nothing but the JSON on stdout
    assert [r["key"] for r in doc["rows"]] == ["retrieval"] and doc["rows"][0]["summary"]["n"] == 5
    assert "queries" not in doc["rows"][0] and doc["outputs"]["json"] == str(out / "results.json")
    assert "evaluating 5 queries" in captured.err


def test_eval_command_errors(plane_world, tmp_path, capsys):
    base = ["eval", "--map", str(plane_world / "map"), "--out", str(tmp_path)]
    assert main(base + ["--queries", str(plane_world / "robot"), "--rows", "bogus"]) == 2
    assert "valid: retrieval, ours, raw, sfm, sift" in capsys.readouterr().err
    assert main(base + ["--queries", str(plane_world / "robot"), "--rows", "raw"]) == 2
    assert "--raw-map" in capsys.readouterr().err
    assert main(base) == 2 and "--queries" in capsys.readouterr().err
    assert main(base + ["--queries", str(tmp_path / "none")]) == 2


def test_parse_rows():
    assert parse_rows("sift, ours,sift") == ["sift", "ours"]
    with pytest.raises(ValueError, match="valid"):
        parse_rows("")


def test_runner_missing_map_is_an_error(plane_world):
    qs = read_robot_run(plane_world / "robot")
    with pytest.raises(ValueError, match="'raw' map"):
        evaluate(["raw"], qs, {"lidar": None, "raw": None})


def test_explicit_7scenes_queries_are_evaluated_whole(plane_world, tmp_path, capsys):
    """--queries with a 7-Scenes folder: every frame is a query (no --db-step split of it)."""
    q = tmp_path / "frames"
    q.mkdir()
    for k in range(7):
        np.savetxt(q / f"frame-{k:06d}.pose.txt", np.eye(4))
        cv2.imwrite(str(q / f"frame-{k:06d}.color.png"), np.full((480, 640, 3), 30 * k, np.uint8))
    out = tmp_path / "res"
    rc = main(["eval", "--map", str(plane_world / "map"), "--queries", str(q), "--queries-format",
               "7scenes", "--db-step", "2", "--rows", "retrieval", "--retriever", "thumbnail",
               "--out", str(out)])
    assert rc == 0
    assert "evaluating 7 queries" in capsys.readouterr().err  # progress on stderr
    assert json.loads((out / "results.json").read_text())["rows"][0]["summary"]["n"] == 7


def test_gt_file_queries_need_a_camera(plane_world, tmp_path, capsys):
    gt = plane_world / "robot" / "poses.txt"
    base = ["eval", "--map", str(plane_world / "map"), "--queries", str(plane_world / "robot" / "images"),
            "--gt", str(gt), "--rows", "sift", "--retriever", "thumbnail", "--out", str(tmp_path / "r")]
    assert main(base) == 2 and "--camera" in capsys.readouterr().err
    cam = P.CAMERA
    spec = f"{cam.model}:" + ",".join(str(float(x)) for x in cam.params)
    assert main(base + ["--camera", spec]) == 0
    data = json.loads((tmp_path / "r" / "results.json").read_text())
    assert data["rows"][0]["summary"]["n"] == 5 and data["rows"][0]["summary"]["failed"] == 1


def test_variant_rows_run_paired(plane_world, tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["eval", "--map", str(plane_world / "map"), "--queries", str(plane_world / "robot"),
               "--rows", "sift", "--retriever", "thumbnail", "--out", str(out),
               "--variant", "opencv:sift.pnp_method=magsac"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| SIFT + PnP-RANSAC on the LiDAR map [opencv] | SIFT + PnP-RANSAC on the LiDAR map |" in printed
    data = json.loads((out / "results.json").read_text())
    assert [r["key"] for r in data["rows"]] == ["sift", "sift@opencv"]
    base, var = data["rows"]
    assert {q["info"]["pnp"] for q in base["queries"] if "pnp" in q["info"]} == {"poselib"}
    assert {q["info"]["pnp"] for q in var["queries"] if "pnp" in q["info"]} == {"magsac"}
    assert var["paired"]["n"] == 5 and var["paired"]["both"] == 4 and base["paired"] is None
    for bad in ("opencv", "x:ours=1", "x:bogus.k=1"):
        assert main(["eval", "--map", str(plane_world / "map"), "--queries", str(plane_world / "robot"),
                     "--variant", bad, "--out", str(tmp_path)]) == 2
