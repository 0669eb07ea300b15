"""bench/tum_depth_clock.py: on a synthetic TUM folder whose depth images were taken 30 ms
before their stamps while the camera swings, the map's pose check is best at that offset."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "mapstore"))

import tum_depth_clock  # noqa: E402

LAG_S = 0.030


def _swinging_tum(root: Path) -> None:
    import cv2

    from cloudvision_vps.geometry import Camera, Pose, so3_exp
    from synth import T_CAM_LIDAR, Room, texture_png

    room = Room()
    depth_cam = Camera.pinhole(640, 480, 525.0, 525.0, 319.5, 239.5)  # the TUM reader's default

    def pose(t: float) -> Pose:  # the camera swings +-0.5 rad about the vertical at 1.5 Hz
        yaw = 0.5 * np.sin(2 * np.pi * 1.5 * (t - 100.0))
        return Pose(so3_exp(np.array([0, 0, yaw])), [0.0, 0.5, 1.4]) @ T_CAM_LIDAR.inverse()

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    ts = 100.0 + np.arange(18) / 30.0
    rgb, dep, gt = [], [], []
    for i, t in enumerate(ts):
        (root / "rgb" / f"{t:.6f}.png").write_bytes(texture_png(i))
        d = room.depth(depth_cam, pose(t - LAG_S))  # taken LAG_S before its stamp
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), np.round(d * 5000).astype(np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep.append(f"{t:.6f} depth/{t:.6f}.png")
        T = pose(t)
        gt.append(f"{t:.6f} " + " ".join(f"{x:.9f}" for x in [*T.t, *T.quat_xyzw()]))
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(dep) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    (root / "map_frames.txt").write_text("".join(f"{t:.6f}\n" for t in ts))
    (root / "db_frames.txt").write_text("".join(f"{t:.6f}\n" for t in ts[::3]))


def test_the_pose_check_is_best_at_the_depth_clock(tmp_path):
    _swinging_tum(tmp_path)
    rows = {r["depth_time_offset_ms"]: r for r in tum_depth_clock.scan(tmp_path, [None, -30.0])}
    assert rows[-30.0]["frames"] >= 4
    # the true clock: the registration's own noise; the colour image's pose: 30 ms of a swing
    # of up to 270 deg/s (the corrections are relative to the neighbours, as misplaced)
    assert rows[-30.0]["median_r_deg"] < 0.1, rows
    assert rows[None]["median_r_deg"] > 5 * rows[-30.0]["median_r_deg"], rows
