"""SIFT features and matching shared by the classical baselines (hloc's SIFT recipe).

Keypoints are in OpenCV pixel coordinates (centre of the top-left pixel at (0, 0)).
Descriptors are RootSIFT (L1-normalise, square root), so that the dot product of two
descriptors is the Hellinger kernel and L2 distance is sqrt(2 - 2 * dot).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Camera


@dataclass(frozen=True)
class Features:
    """``keypoints`` (N, 2) float64 pixels, ``descriptors`` (N, 128) float32 RootSIFT."""

    keypoints: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    def subset(self, mask: np.ndarray) -> "Features":
        return Features(self.keypoints[mask], self.descriptors[mask])


def _check_rgb(image_rgb: np.ndarray) -> np.ndarray:
    img = np.asarray(image_rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
    return img


def extract_sift(image_rgb: np.ndarray, max_keypoints: int = 4096) -> Features:
    """SIFT on an (H, W, 3) uint8 RGB image: the ``max_keypoints`` strongest keypoints."""
    import cv2

    gray = cv2.cvtColor(_check_rgb(image_rgb), cv2.COLOR_RGB2GRAY)
    sift = cv2.SIFT_create(nfeatures=max_keypoints)
    kps, desc = sift.detectAndCompute(gray, None)
    if desc is None or not kps:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
    kp = np.array([k.pt for k in kps], dtype=np.float64)
    d = desc.astype(np.float32)
    d /= np.maximum(d.sum(axis=1, keepdims=True), 1e-12)
    d = np.sqrt(d)
    return Features(kp, d)


def undistort_pixels(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of ``camera`` -> (N, 2) pixels of its distortion-free pinhole (same K)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if camera.is_pinhole or len(uv) == 0:
        return uv.copy()
    rays = camera.unproject(uv)
    return rays[:, :2] * np.array([camera.fx, camera.fy]) + camera.c


def match_mutual_ratio(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """Mutual nearest neighbours that pass Lowe's ratio test (both directions).

    desc_a (N, D) float32 and desc_b (M, D) float32, rows unit-norm (RootSIFT).
    Returns (K, 2) int64 index pairs (i into a, j into b).
    """
    a = np.asarray(desc_a, dtype=np.float32)
    b = np.asarray(desc_b, dtype=np.float32)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"descriptors must be (N, D) and (M, D), got {a.shape} and {b.shape}")
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    sim = a @ b.T
    dist2 = np.maximum(2.0 - 2.0 * sim, 0.0)

    def best_two(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        part = np.argpartition(d, 1, axis=1)[:, :2]
        dd = np.take_along_axis(d, part, axis=1)
        order = np.argsort(dd, axis=1)
        return np.take_along_axis(part, order, axis=1)[:, 0], np.sort(dd, axis=1)

    nn_ab, d_ab = best_two(dist2)
    nn_ba, d_ba = best_two(dist2.T)
    r2 = ratio * ratio
    i = np.arange(len(a))
    ok = (nn_ba[nn_ab] == i) & (d_ab[:, 0] < r2 * d_ab[:, 1])
    ok &= d_ba[nn_ab, 0] < r2 * d_ba[nn_ab, 1]
    return np.stack([i[ok], nn_ab[ok]], axis=1).astype(np.int64)
