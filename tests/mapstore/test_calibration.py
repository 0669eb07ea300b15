"""Calibration refinement on a synthetic RGB-D recording whose colour camera is distorted and
offset from the depth camera (7-Scenes layout: depth back-projected with its own camera, the
colour images rendered by the TRUE camera at ``T_world_depth @ E``; the recording says nominal
pinhole and identity). The colour images carry a 3-D value-noise texture, so SIFT matches are
multi-view consistent. Recovery of focal lengths, principal point, k1/k2 and the extrinsic."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, Pose, so3_exp
from cloudvision_vps.mapstore.build import BuildOptions, build_map
from cloudvision_vps.mapstore.build.calibration import camera_difference_px, refine_calibration
from cloudvision_vps.mapstore.readers import read_recording

W, H = 240, 180
TRUE = Camera("OPENCV", W, H, [191.0, 190.0, 122.0, 94.0, 0.12, -0.2, 0, 0])
NOMINAL = Camera.pinhole(W, H, 197.0, 197.0, 120.0, 90.0)  # 3 % focal, 2 + 4 px off, no distortion
DEPTH = Camera.pinhole(W, H, 220.0, 220.0, 120.0, 90.0)
_AXIS = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
E = Pose(so3_exp(np.radians(1.2) * _AXIS), [0.025, 0.0, 0.004])  # T_depth_colour: 1.2 deg, 2.5 cm


def _noise(P: np.ndarray, seed: int = 0) -> np.ndarray:
    """Three octaves of trilinear 3-D value noise at points (N, 3)."""
    rng = np.random.default_rng(seed)
    out = np.zeros(len(P))
    for cell, w in ((0.04, 0.5), (0.11, 0.3), (0.31, 0.2)):
        G = rng.random((37, 37, 37))
        q = P / cell
        i0 = np.floor(q).astype(int)
        f = q - i0
        f = f * f * (3 - 2 * f)
        for c in np.ndindex(2, 2, 2):
            idx = (i0 + c) % 37
            wgt = np.prod(np.where(np.array(c, bool), f, 1 - f), axis=1)
            out += w * wgt * G[idx[:, 0], idx[:, 1], idx[:, 2]]
    return out


def _render(room, cam: Camera, T_world_cam: Pose) -> np.ndarray:
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rays = cam.unproject(np.stack([u.ravel(), v.ravel()], -1).astype(float))
    d = (rays / np.linalg.norm(rays, axis=1, keepdims=True)) @ T_world_cam.R.T
    t = room.cast(T_world_cam.t, d)
    g = _noise(T_world_cam.t + d * np.where(np.isfinite(t), t, 0)[:, None])
    img = np.clip(40 + 190 * (g - 0.2) / 0.6, 0, 255).reshape(cam.height, cam.width).astype(np.uint8)
    return np.repeat(img[..., None], 3, 2)


def _handheld(n: int) -> list[Pose]:
    """A hand-held path: 1.2 m along the room, yawing 90 deg with pitch and roll wobbles."""
    R_body_cam = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # optical z = body x
    out = []
    for s in np.linspace(0, 1, n):
        yaw, pitch, roll = np.radians([90 * s - 30 + 20 * np.sin(2 * np.pi * s),
                                       25 * np.sin(3 * np.pi * s), 12 * np.sin(4.6 * np.pi * s)])
        R = so3_exp([0, 0, yaw]) @ so3_exp([0, pitch, 0]) @ so3_exp([roll, 0, 0]) @ R_body_cam
        out.append(Pose(R, [-2.0 + 1.2 * s, -0.8 + 0.6 * np.sin(3 * s), 1.3 + 0.2 * np.cos(4 * s)]))
    return out


@pytest.fixture(scope="module")
def rgbd_map(tmp_path_factory):
    import cv2
    from synth import Room

    root = tmp_path_factory.mktemp("calib") / "rgbd"
    root.mkdir()
    room = Room()
    for i, T_world_depth in enumerate(_handheld(16)):
        stem = root / f"frame-{i:06d}"
        d = room.depth(DEPTH, T_world_depth)
        cv2.imwrite(f"{stem}.depth.png", np.round(d * 1000).astype(np.uint16))
        cv2.imwrite(f"{stem}.color.png", _render(room, TRUE, T_world_depth @ E))
        np.savetxt(f"{stem}.pose.txt", T_world_depth.matrix())
    rec = read_recording(root, "7scenes", color_camera=NOMINAL,
                         depth_intrinsics=(DEPTH.fx, DEPTH.fy, *DEPTH.c))
    return build_map(rec, BuildOptions(every=1, calibration="off"))


def test_recovers_camera_and_extrinsic(rgbd_map):
    m = rgbd_map
    truth = [im.T_map_cam @ E for im in m.images]
    before = camera_difference_px(TRUE, m.images[0].camera)
    rep = refine_calibration(m, apply="auto")
    assert rep["applied"] and rep["helps"]
    assert rep["holdout_median_after_px"] < 0.5 * rep["holdout_median_before_px"]
    cam = m.images[0].camera
    assert cam.model == "OPENCV"
    fx, fy, cx, cy, k1, k2 = cam.params[:6]
    assert abs(fx / TRUE.fx - 1) < 0.005 and abs(fy / TRUE.fy - 1) < 0.005
    assert np.abs(cam.c - TRUE.c).max() < 1.5
    assert abs(k1 - 0.12) < 0.03 and abs(k2 + 0.2) < 0.1
    dt, dr = Pose.from_matrix(np.array(rep["Delta_T_cam_old_cam_new"])).distance(E)
    assert dt < 0.005 and dr < 0.15
    for im, T in zip(m.images, truth):
        assert im.T_map_cam.distance(T)[1] < 0.15
    after = camera_difference_px(TRUE, cam, (Pose.from_matrix(np.array(rep["Delta_T_cam_old_cam_new"])).inverse() @ E).R)
    assert after["max_px"] < 0.1 * before["max_px"]
    assert m.metadata["calibration_refinement"]["applied"]


def test_report_only_leaves_the_map(rgbd_map):
    m = rgbd_map
    cams = [im.camera for im in m.images]
    rep = refine_calibration(m, apply=False)
    assert not rep["applied"] and [im.camera for im in m.images] == cams
    assert "calibration_refinement" in m.metadata


def test_refuses_bad_input(rgbd_map):
    from dataclasses import replace

    with pytest.raises(ValueError, match="at least three database images"):
        refine_calibration(replace(rgbd_map, images=rgbd_map.images[:2]))
    with pytest.raises(ValueError, match="unknown camera parameter"):
        refine_calibration(rgbd_map, free=("fx", "k9"))
