"""Query-set readers: synthetic robot run and the 7-Scenes split."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from cloudvision_vps.evaluation.queries import (
    QuerySetError, read_7scenes_queries, read_negatives, read_pose_file_queries, read_queries,
    read_robot_negatives, read_robot_run, seven_scenes_split,
)
from cloudvision_vps.geometry import Camera, Pose, so3_exp


def _robot_run(root, n=3):
    robot = root / "robot"
    (robot / "images").mkdir(parents=True)
    cam = Camera.pinhole(64, 48, 50.0, 50.0, 31.5, 23.5)
    (robot / "camera.json").write_text(json.dumps(cam.to_dict()))
    lines = []
    for i in range(n):
        T = Pose(so3_exp([0.0, 0.1 * i, 0.0]), [i, 0.5, 0.0])
        cv2.imwrite(str(robot / "images" / f"{i:06d}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
        lines.append(f"{i:06d}.png " + " ".join(map(str, [*T.t, *T.quat_xyzw()])))
    (robot / "poses.txt").write_text("\n".join(lines) + "\n")
    return cam


def test_robot_run(tmp_path):
    cam = _robot_run(tmp_path)
    for folder in (tmp_path, tmp_path / "robot"):
        qs = read_queries(folder)
        assert qs.format == "robot" and len(qs) == 3
    q = qs.queries[2]
    assert q.camera == cam or np.allclose(q.camera.params, cam.params)
    assert np.allclose(q.T_map_cam.t, [2, 0.5, 0]) and np.allclose(q.T_map_cam.R, so3_exp([0, 0.2, 0]))
    img = q.load_rgb()
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and img[0, 0, 0] == 80
    assert len(qs.head(2)) == 2 and qs.head(2).queries[1].name == "000002.png"


def test_robot_run_errors(tmp_path):
    _robot_run(tmp_path)
    poses = tmp_path / "robot" / "poses.txt"
    poses.write_text("000000.png 1 2 3\n")
    with pytest.raises(QuerySetError, match="poses.txt: line 1"):
        read_robot_run(tmp_path)
    poses.write_text("missing.png 0 0 0 0 0 0 1\n")
    with pytest.raises(QuerySetError, match="missing.png"):
        read_robot_run(tmp_path)
    with pytest.raises(QuerySetError, match="camera.json"):
        read_robot_run(tmp_path / "nowhere")


def test_7scenes_split_rule():
    db, q = seven_scenes_split(list(range(150, 200)))
    assert db == [150, 160, 170, 180, 190] and len(q) == 45 and 150 not in q and 151 in q


@pytest.mark.shared
def test_7scenes_queries(shared_data):
    folder = shared_data / "7scenes-redkitchen-50"
    qs = read_7scenes_queries(folder)
    assert len(qs) == 45 and qs.metadata["database_frames"] == [150, 160, 170, 180, 190]
    q = qs.queries[0]
    assert q.name == "frame-000151.color.png"
    assert np.allclose(q.camera.params, [525, 525, 320, 240])
    R = q.T_map_cam.R
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12 and np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    raw = np.loadtxt(folder / "frame-000151.pose.txt")
    assert np.allclose(q.T_map_cam.t, raw[:3, 3]) and np.abs(R - raw[:3, :3]).max() < 1e-3
    with pytest.raises(QuerySetError, match="also a database image"):
        read_7scenes_queries(folder, exclude_names={"frame-000151.color.png"})


def test_7scenes_projects_rotations(tmp_path):
    T = np.eye(4)
    T[:3, :3] = so3_exp([0.2, -0.1, 0.3]) * 0.9997  # off SO(3), as 7-Scenes drifts
    for n in range(0, 12):
        np.savetxt(tmp_path / f"frame-{n:06d}.pose.txt", T)
        cv2.imwrite(str(tmp_path / f"frame-{n:06d}.color.png"), np.zeros((480, 640, 3), np.uint8))
    qs = read_queries(tmp_path)
    assert qs.format == "7scenes" and [q.name for q in qs.queries][:2] == ["frame-000001.color.png", "frame-000002.color.png"]
    assert len(qs) == 12 - 2  # 0 and 10 are database frames
    assert np.linalg.det(qs.queries[0].T_map_cam.R) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(qs.queries[0].T_map_cam.R, so3_exp([0.2, -0.1, 0.3]), atol=1e-9)


def _seven_scenes(folder, n=12):
    T = np.eye(4)
    for k in range(n):
        np.savetxt(folder / f"frame-{k:06d}.pose.txt", T)
        cv2.imwrite(str(folder / f"frame-{k:06d}.color.png"), np.zeros((48, 64, 3), np.uint8))


def test_explicit_7scenes_query_set_is_read_whole(tmp_path):
    _seven_scenes(tmp_path)
    qs = read_7scenes_queries(tmp_path, step=None)
    assert len(qs) == 12  # no database split of a folder given as the query set
    qs = read_7scenes_queries(tmp_path, step=None, exclude_names={"frame-000003.color.png"})
    assert len(qs) == 11 and qs.metadata["excluded_database_frames"] == ["frame-000003.color.png"]
    with pytest.raises(QuerySetError, match="no query frames"):
        read_7scenes_queries(tmp_path, step=None, exclude_names={f"frame-{k:06d}" for k in range(12)})


def test_pose_file_queries(tmp_path):
    (tmp_path / "rgb").mkdir()
    cam = Camera.pinhole(64, 48, 50.0, 50.0, 31.5, 23.5)
    T = Pose(so3_exp([0.0, 0.3, 0.0]), [1.0, 2.0, 3.0])
    for name in ("a.png", "b.jpg", "rgb/123.456.jpg"):
        cv2.imwrite(str(tmp_path / name), np.full((48, 64, 3), 7, np.uint8))
    (tmp_path / "rgb.txt").write_text("# tum\n123.456 rgb/123.456.jpg\n")
    pose = " ".join(map(str, [*T.t, *T.quat_xyzw()]))
    gt = tmp_path / "gt.txt"
    gt.write_text(f"# name tx ty tz qx qy qz qw\na.png {pose}\nb {pose}\n123.456 {pose}\n")
    qs = read_pose_file_queries(tmp_path, gt, cam)
    assert [q.image_path.name for q in qs.queries] == ["a.png", "b.jpg", "123.456.jpg"]
    assert np.allclose(qs.queries[2].T_map_cam.R, T.R) and np.allclose(qs.queries[1].T_map_cam.t, T.t)
    assert qs.queries[0].load_rgb().shape == (48, 64, 3)
    gt.write_text(f"c.png {pose}\n")
    with pytest.raises(QuerySetError, match="line 1: no image 'c.png'"):
        read_pose_file_queries(tmp_path, gt, cam)
    gt.write_text("a.png 1 2 3\n")
    with pytest.raises(QuerySetError, match="line 1: expected"):
        read_pose_file_queries(tmp_path, gt, cam)
    with pytest.raises(QuerySetError, match="not found"):
        read_pose_file_queries(tmp_path, tmp_path / "none.txt", cam)


def test_robot_run_as_negatives(tmp_path):
    """Another world's robot run: its images with its own camera, no pose read."""
    cam = _robot_run(tmp_path, n=4)
    qs = read_robot_negatives(tmp_path / "robot", 3)
    assert qs.format == "negatives" and len(qs) == 3
    assert all(q.T_map_cam is None and np.allclose(q.camera.params, cam.params) for q in qs.queries)
    (tmp_path / "robot" / "camera.json").write_text("{}")
    with pytest.raises(QuerySetError, match="not a valid camera"):
        read_robot_negatives(tmp_path / "robot")


def test_negatives(tmp_path):
    _seven_scenes(tmp_path, 5)
    cv2.imwrite(str(tmp_path / "frame-000000.depth.png"), np.zeros((48, 64), np.uint16))
    cam = Camera.pinhole(64, 48, 50.0, 50.0, 31.5, 23.5)
    qs = read_negatives(tmp_path, cam)
    assert len(qs) == 5 and all(q.T_map_cam is None for q in qs.queries)
    assert len(read_negatives(tmp_path, cam, 2)) == 2
    with pytest.raises(QuerySetError, match="no images"):
        read_negatives(tmp_path / "rgb" if (tmp_path / "rgb").mkdir() is None else tmp_path, cam)
