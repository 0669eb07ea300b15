"""Small synthetic problems with known poses: a textured box room rendered by ray casting.

The room is the box [-2, 2] x [-2, 2] x [0, 2.5] m; each wall carries a procedural texture
(a sum of random 2-D sinusoids and smooth blobs in the wall's own coordinates, metres), so
images are exact functions of the pose. Seen from inside, a box is convex: every wall point
in the field of view is visible, which makes co-visibility exact.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, so3_exp

LO = np.array([-2.0, -2.0, 0.0])
HI = np.array([2.0, 2.0, 2.5])


class RoomScene:
    def __init__(self, seed: int = 0, n_waves: int = 24):
        rng = np.random.default_rng(seed)
        # per wall (6) and channel (3): frequencies (cycles/m), directions, phases, amplitudes
        self.freq = rng.uniform(0.5, 6.0, (6, 3, n_waves))
        ang = rng.uniform(0, np.pi, (6, 3, n_waves))
        self.dirs = np.stack([np.cos(ang), np.sin(ang)], -1)
        self.phase = rng.uniform(0, 2 * np.pi, (6, 3, n_waves))
        self.amp = rng.uniform(0.3, 1.0, (6, 3, n_waves)) / np.sqrt(n_waves)
        self.blobs = rng.uniform(-2.0, 2.5, (6, 40, 2))
        self.blob_col = rng.uniform(-0.6, 0.6, (6, 40, 3))

    def texture(self, wall: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """wall (N,) int, wall coordinates a, b (N,) -> (N, 3) RGB in [0, 1]."""
        ab = np.stack([a, b], -1)  # (N, 2)
        out = np.zeros((len(a), 3))
        for w in range(6):
            m = wall == w
            if not np.any(m):
                continue
            x = ab[m]
            proj = np.einsum("nd,ckd->nck", x, self.dirs[w])  # (n, 3, K)
            val = np.sum(self.amp[w] * np.sin(2 * np.pi * self.freq[w] * proj + self.phase[w]), -1)
            d2 = np.sum((x[:, None] - self.blobs[w][None]) ** 2, -1)  # (n, 40)
            val += np.exp(-d2 / 0.02) @ self.blob_col[w]
            out[m] = val
        return np.clip(0.5 + 0.35 * out, 0.0, 1.0)

    def render(self, camera: Camera, T_map_cam: Pose) -> tuple[np.ndarray, np.ndarray]:
        """-> image (H, W, 3) uint8 RGB, depth (H, W) float64 (z in the camera frame)."""
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        rays = camera.unproject(np.stack([u.ravel(), v.ravel()], -1).astype(np.float64))
        d = rays @ T_map_cam.R.T
        c = T_map_cam.t
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(d > 0, HI, LO)
            t_axis = (bound - c) / d
        t_axis = np.where(np.isfinite(t_axis) & (t_axis > 0), t_axis, np.inf)
        axis = np.argmin(t_axis, 1)
        t = t_axis[np.arange(len(d)), axis]
        hit = c + t[:, None] * d
        wall = axis * 2 + (d[np.arange(len(d)), axis] > 0)
        other = np.array([[1, 2], [0, 2], [0, 1]])[axis]
        a = hit[np.arange(len(d)), other[:, 0]]
        b = hit[np.arange(len(d)), other[:, 1]]
        rgb = self.texture(wall, a, b)
        img = (rgb.reshape(camera.height, camera.width, 3) * 255 + 0.5).astype(np.uint8)
        return img, t.reshape(camera.height, camera.width)  # rays have z = 1: t is the depth

    def points(self, spacing: float = 0.05) -> np.ndarray:
        """Grid points on all six walls (N, 3) float32."""
        out = []
        for ax in range(3):
            o = [i for i in range(3) if i != ax]
            ga = np.arange(LO[o[0]] + spacing / 2, HI[o[0]], spacing)
            gb = np.arange(LO[o[1]] + spacing / 2, HI[o[1]], spacing)
            A, B = np.meshgrid(ga, gb)
            for val in (LO[ax], HI[ax]):
                p = np.zeros((A.size, 3))
                p[:, ax], p[:, o[0]], p[:, o[1]] = val, A.ravel(), B.ravel()
                out.append(p)
        return np.concatenate(out).astype(np.float32)


def look_at(center, target, up=(0.0, 0.0, 1.0)) -> Pose:
    """T_map_cam of an optical-frame camera at ``center`` looking at ``target``."""
    c, t, up = (np.asarray(x, dtype=np.float64) for x in (center, target, up))
    z = t - c
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return Pose(np.stack([x, y, z], 1), c)


def perturb(T: Pose, dt_m: float, dr_deg: float, rng: np.random.Generator) -> Pose:
    """T_map_cam moved by dt_m in a random direction and rotated by dr_deg about its centre."""
    a = rng.normal(size=3)
    w = rng.normal(size=3)
    R = so3_exp(np.radians(dr_deg) * w / np.linalg.norm(w))
    return Pose(T.R @ R, T.t + dt_m * a / np.linalg.norm(a))


@dataclass
class SimpleImage:
    name: str
    camera: Camera
    T_map_cam: Pose
    data: bytes
    timestamp: float | None = None


@dataclass
class SimpleMap:
    points: np.ndarray
    images: list
    covis_indptr: np.ndarray
    covis_indices: np.ndarray
    colors: np.ndarray | None = None
    intensity: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)


def encode_png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image[:, :, ::-1])
    assert ok
    return buf.tobytes()


def make_map(scene: RoomScene, camera: Camera, poses: list[Pose], spacing: float = 0.05):
    """A map of the room: points, one PNG database image per pose, exact co-visibility."""
    pts = scene.points(spacing)
    images, lists = [], []
    for i, T in enumerate(poses):
        img, _ = scene.render(camera, T)
        _, valid = camera.project(T.inverse().transform(pts))
        lists.append(np.flatnonzero(valid).astype(np.int32))
        images.append(SimpleImage(f"{i:06d}.png", camera, T, encode_png(img), float(i)))
    indptr = np.concatenate([[0], np.cumsum([len(x) for x in lists])]).astype(np.int64)
    try:
        from cloudvision_vps.mapstore.format import DatabaseImage, MapData
    except ImportError:
        return SimpleMap(pts, images, indptr, np.concatenate(lists))
    dbs = [DatabaseImage(x.name, x.camera, x.T_map_cam, x.data, x.timestamp) for x in images]
    return MapData(pts, dbs, indptr, np.concatenate(lists))


def orbit_poses(n: int, radius: float = 0.6, height: float = 1.2, phase: float = 0.0) -> list[Pose]:
    """Cameras on a circle around the room centre looking outwards at the walls."""
    out = []
    for k in range(n):
        a = phase + 2 * np.pi * k / n
        c = np.array([radius * np.cos(a), radius * np.sin(a), height])
        tgt = c + np.array([np.cos(a), np.sin(a), -0.15])
        out.append(look_at(c, tgt))
    return out


def simple_features(image: np.ndarray, strides=(1, 2, 4)) -> tuple[list, list]:
    """Hand-made dense features (numpy twin of the tiny ONNX test model): per stride, the
    area-downsampled, blurred image with its Sobel gradients, L2-normalised over channels.
    -> features [(C, H_l, W_l) float32], confidences [(H_l, W_l) float32]."""
    import cv2

    x = image.astype(np.float32) / 255.0
    feats, confs = [], []
    for s in strides:
        h, w = image.shape[0] // s, image.shape[1] // s
        y = cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) if s > 1 else x
        y = cv2.GaussianBlur(y, (5, 5), 1.0)
        gx = cv2.Sobel(y, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(y, cv2.CV_32F, 0, 1, ksize=3)
        f = np.concatenate([y - 0.5, gx, gy], axis=2).transpose(2, 0, 1)
        f = f / np.maximum(np.linalg.norm(f, axis=0, keepdims=True), 1e-6)
        feats.append(np.ascontiguousarray(f, dtype=np.float32))
        confs.append(np.full((h, w), 0.8, dtype=np.float32))
    return feats, confs


def scored_result(T_cam_map: Pose, status: str = "converged", cost: float = 1.0,
                  n: int = 400, noise: float = 0.01, seed: int = 0):
    """An ``lm.AlignResult`` with consistent per-point score terms (so that the verdict can
    compute its covariance): ``n`` points spread over a 480x360 image, residual Jacobians
    (2, 6) of a camera 2 m in front of a wall, residuals ``noise`` per channel."""
    from cloudvision_vps.server.engine import lm

    rng = np.random.default_rng(seed)
    uv = rng.uniform([0, 0], [480, 360], size=(n, 2))
    x, y, z = (uv[:, 0] - 240) / 300 * 2.0, (uv[:, 1] - 180) / 300 * 2.0, np.full(n, 2.0)
    J = np.zeros((n, 2, 6))
    J[:, 0, 0], J[:, 0, 2] = 300 / z, -300 * x / z ** 2
    J[:, 1, 1], J[:, 1, 2] = 300 / z, -300 * y / z ** 2
    J[:, 0, 3:] = np.stack([-300 * x * y / z ** 2, 300 * (1 + x ** 2 / z ** 2), -300 * y / z], 1)
    J[:, 1, 3:] = np.stack([-300 * (1 + y ** 2 / z ** 2), 300 * x * y / z ** 2, 300 * x / z], 1)
    r = rng.normal(0.0, noise, size=(n, 2))
    H = np.einsum("nki,nkj->ij", J, J)
    scores = np.einsum("nki,nk->ni", J, r)
    return lm.AlignResult(T_cam_map, status, "", cost, 5, n, H, noise ** 2, (), scores, uv, J)
