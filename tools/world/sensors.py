"""Sensor models: camera development (exposure, blur, noise), a VLP-16-like LiDAR, mounts.

Frames: base = robot body (x forward, y left, z up, on the floor); lidar = like the base
(x forward, y left, z up), mounted on top; camera = OpenCV optical (x right, y down, z forward).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Pose

from .trajectory import rot_zyx

# camera optical axes expressed in the base frame: x_cam = -y_base, y_cam = -z_base, z_cam = x_base
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_mount(xyz, yaw_deg=0.0, pitch_down_deg=0.0, roll_deg=0.0) -> Pose:
    """T_base_cam of a forward-looking camera at ``xyz`` (base frame) turned by yaw (left
    positive), pitched down and rolled (degrees)."""
    R = rot_zyx(np.deg2rad(yaw_deg), np.deg2rad(pitch_down_deg), np.deg2rad(roll_deg)) @ R_BASE_OPTICAL
    return Pose(R, np.asarray(xyz, float))


def lidar_mount(xyz, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0) -> Pose:
    """T_base_lidar."""
    return Pose(rot_zyx(*np.deg2rad([yaw_deg, pitch_deg, roll_deg])), np.asarray(xyz, float))


@dataclass(frozen=True)
class CameraEffects:
    """How a rendered radiance image becomes a recorded 8-bit image."""

    exposure: float = 1.0          # gain on the radiance
    noise: float = 0.01            # std of additive read noise (fraction of full scale)
    shot_noise: float = 0.01       # std of signal-dependent noise at full scale
    blur_sigma: float = 0.0        # px, Gaussian (defocus)
    motion_blur_px: float = 0.0    # px, horizontal box blur (camera turning)
    vignetting: float = 0.15       # relative brightness loss at the corners


def develop_image(radiance: np.ndarray, effects: CameraEffects, rng: np.random.Generator) -> np.ndarray:
    """Radiance (H, W, 3) float32 linear -> (H, W, 3) uint8 sRGB with ``effects``."""
    import cv2

    from .scene import to_srgb8

    r = np.asarray(radiance, np.float32)
    if r.ndim != 3 or r.shape[2] != 3:
        raise ValueError(f"radiance must be (H, W, 3), got {r.shape}")
    H, W = r.shape[:2]
    img = r * np.float32(effects.exposure)
    if effects.vignetting > 0:
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        rr = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
        img *= (1.0 - effects.vignetting * rr)[..., None]
    if effects.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), effects.blur_sigma)
    if effects.motion_blur_px >= 1.0:
        k = int(round(effects.motion_blur_px)) | 1
        img = cv2.blur(img, (k, 1))
    if effects.noise > 0 or effects.shot_noise > 0:
        std = np.sqrt(effects.noise ** 2 + effects.shot_noise ** 2 * np.clip(img, 0, None))
        img = img + (rng.standard_normal(img.shape).astype(np.float32) * std).astype(np.float32)
    return to_srgb8(img)


@dataclass(frozen=True)
class LidarSpec:
    """A Velodyne VLP-16-like spinning LiDAR (all beams fire at once per azimuth step; the scan
    is taken at the frame time, without motion distortion)."""

    beams: int = 16
    fov_deg: tuple[float, float] = (-15.0, 15.0)
    azimuth_step_deg: float = 0.2
    min_range: float = 0.4
    max_range: float = 100.0
    range_noise: float = 0.01          # m, std of Gaussian range noise
    dropout: float = 0.01              # probability that a return is lost

    def directions(self) -> np.ndarray:
        """(beams * n_az, 3) float64 unit ray directions in the LiDAR frame, azimuth-major."""
        el = np.deg2rad(np.linspace(self.fov_deg[0], self.fov_deg[1], self.beams))
        n_az = int(round(360.0 / self.azimuth_step_deg))
        az = np.deg2rad(np.arange(n_az) * self.azimuth_step_deg)
        A, E = np.meshgrid(az, el, indexing="ij")
        return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)


def lidar_scan(scene, T_world_lidar: Pose, spec: LidarSpec, rng: np.random.Generator,
               return_tri: bool = False):
    """One scan -> (N, 4) float32 (x, y, z, intensity in [0, 1]) in the LiDAR frame
    (``return_tri``: and the (N,) int64 triangle each return hit).
    Intensity = surface albedo (luminance) x |cos(incidence)|."""
    d_l = spec.directions()
    d_w = d_l @ T_world_lidar.R.T
    hit = scene.cast(T_world_lidar.t[None], d_w)
    rng_m = hit["t"]
    ok = (hit["tri"] >= 0) & (rng_m >= spec.min_range) & (rng_m <= spec.max_range)
    noise = rng.standard_normal(len(d_l)) * spec.range_noise
    keep = rng.random(len(d_l)) >= spec.dropout
    ok &= keep
    idx = np.nonzero(ok)[0]
    r = rng_m[idx] + noise[idx]
    pts = d_l[idx] * r[:, None]
    alb = scene.albedo(hit["tri"][idx], hit["bary"][idx], None)
    lum = alb @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    cos = np.abs(np.einsum("ij,ij->i", hit["normal"][idx], d_w[idx]))
    inten = np.clip(lum * cos, 0.0, 1.0)
    scan = np.column_stack([pts, inten]).astype(np.float32)
    return (scan, hit["tri"][idx]) if return_tri else scan
