"""Camera models with COLMAP names and parameter orders.

Pixel convention: OpenCV's. The centre of the top-left pixel is (0, 0); pixel (u, v) covers
[u - 0.5, u + 0.5]. COLMAP puts that centre at (0.5, 0.5): subtract 0.5 from COLMAP's cx, cy
at the boundary (``from_colmap(..., pixel_center=0.5)`` does it).

Camera frame: OpenCV / ROS optical (x right, y down, z forward).

| model          | params                                  |
|----------------|-----------------------------------------|
| SIMPLE_PINHOLE | f, cx, cy                               |
| PINHOLE        | fx, fy, cx, cy                          |
| SIMPLE_RADIAL  | f, cx, cy, k                            |
| RADIAL         | f, cx, cy, k1, k2                       |
| OPENCV         | fx, fy, cx, cy, k1, k2, p1, p2          |
| FULL_OPENCV    | fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6 |
| OPENCV_FISHEYE | fx, fy, cx, cy, k1, k2, k3, k4          |
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

PARAM_NAMES: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "OPENCV_FISHEYE": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}
MIN_DEPTH = 1e-6


def _unpack(model: str, p: np.ndarray) -> tuple[float, float, float, float, np.ndarray]:
    """-> fx, fy, cx, cy, dist where dist is (k1..k6, p1, p2) for radial models and
    (k1..k4) for the fisheye model."""
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
        k = np.zeros(8)
        k[: len(p) - 3] = p[3:]
        return fx, fy, cx, cy, k
    fx, fy, cx, cy = p[:4]
    if model == "PINHOLE":
        return fx, fy, cx, cy, np.zeros(8)
    if model == "OPENCV":
        k1, k2, p1, p2 = p[4:8]
        return fx, fy, cx, cy, np.array([k1, k2, 0, 0, 0, 0, p1, p2])
    if model == "FULL_OPENCV":
        k1, k2, p1, p2, k3, k4, k5, k6 = p[4:12]
        return fx, fy, cx, cy, np.array([k1, k2, k3, k4, k5, k6, p1, p2])
    return fx, fy, cx, cy, np.asarray(p[4:8])  # OPENCV_FISHEYE


def _distort_radial(x: np.ndarray, y: np.ndarray, d: np.ndarray):
    """Brown-Conrady with rational radial term. Returns xd, yd and the 2x2 Jacobian entries
    (the identity, as scalars, for a camera without distortion)."""
    if not np.any(d):
        return x, y, (1.0, 0.0, 0.0, 1.0)
    k1, k2, k3, k4, k5, k6, p1, p2 = d
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    rad = a / b
    da = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    db = k4 + r2 * (2 * k5 + 3 * k6 * r2)
    drad_dr2 = (da * b - a * db) / (b * b)
    xd = x * rad + 2 * p1 * xy + p2 * (r2 + 2 * xx)
    yd = y * rad + p1 * (r2 + 2 * yy) + 2 * p2 * xy
    j00 = rad + 2 * drad_dr2 * xx + 2 * p1 * y + 6 * p2 * x
    j01 = 2 * drad_dr2 * xy + 2 * p1 * x + 2 * p2 * y
    j11 = rad + 2 * drad_dr2 * yy + 6 * p1 * y + 2 * p2 * x
    return xd, yd, (j00, j01, j01, j11)


def _distort_fisheye(x: np.ndarray, y: np.ndarray, k: np.ndarray):
    """OpenCV fisheye (equidistant) model. Returns xd, yd and the 2x2 Jacobian entries."""
    k1, k2, k3, k4 = k
    r = np.sqrt(x * x + y * y)
    small = r < 1e-9
    rs = np.where(small, 1.0, r)
    th = np.arctan(rs)
    th2 = th * th
    thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
    dthd_dth = 1 + th2 * (3 * k1 + th2 * (5 * k2 + th2 * (7 * k3 + th2 * 9 * k4)))
    s = np.where(small, 1.0, thd / rs)
    # ds/dr / r, with the r -> 0 limit 2 * (k1 - 1/3)
    ds_dr_over_r = (dthd_dth / (1 + rs * rs) * rs - thd) / rs**3
    ds_dr_over_r = np.where(small, 2.0 * (k1 - 1.0 / 3.0), ds_dr_over_r)
    xd, yd = s * x, s * y
    j00 = s + ds_dr_over_r * x * x
    j01 = ds_dr_over_r * x * y
    j11 = s + ds_dr_over_r * y * y
    return xd, yd, (j00, j01, j01, j11)


def _check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {p.shape}")
    return p


@dataclass(frozen=True)
class Camera:
    """An intrinsic camera model: ``model`` (COLMAP name), image ``width`` and ``height`` in
    pixels and ``params`` (float64) in COLMAP order, pixel centres at integer coordinates."""

    model: str
    width: int
    height: int
    params: np.ndarray

    def __post_init__(self) -> None:
        if self.model not in PARAM_NAMES:
            raise ValueError(f"unknown camera model {self.model!r}; valid: {sorted(PARAM_NAMES)}")
        names = PARAM_NAMES[self.model]
        if isinstance(self.params, (list, tuple)) and any(
                isinstance(x, (bool, np.bool_)) for x in self.params):
            raise ValueError(f"camera params must be numbers, not booleans: {list(self.params)}")
        try:
            p = np.array(self.params, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"camera params must be numbers: {exc}") from None
        if p.shape != (len(names),):
            raise ValueError(
                f"{self.model} takes {len(names)} params ({', '.join(names)}), got {p.size}"
            )
        if not np.all(np.isfinite(p)):
            raise ValueError(f"camera params must be finite, got {p.tolist()}")
        for w_name, w in (("width", self.width), ("height", self.height)):
            if isinstance(w, bool) or int(w) != w or int(w) <= 0:
                raise ValueError(f"camera {w_name} must be a positive integer, got {w!r}")
        n_focal = 1 if names[0] == "f" else 2
        if np.any(p[:n_focal] < np.finfo(np.float64).tiny):  # also denormals (1/f overflows)
            raise ValueError(f"focal length must be a positive normal number, got "
                             f"{p[:n_focal].tolist()}")
        p.setflags(write=False)
        object.__setattr__(self, "params", p)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def pinhole(cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> "Camera":
        return cls("PINHOLE", width, height, np.array([fx, fy, cx, cy]))

    @classmethod
    def from_K(cls, K: np.ndarray, width: int, height: int) -> "Camera":
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        if abs(K[0, 1]) > 1e-9:
            raise ValueError("skewed intrinsics (K[0, 1] != 0) are not supported")
        return cls.pinhole(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])

    @classmethod
    def from_colmap(
        cls, model: str, width: int, height: int, params, pixel_center: float = 0.0
    ) -> "Camera":
        """From a COLMAP camera. COLMAP itself uses ``pixel_center=0.5``; pass it to shift
        the principal point into this project's convention."""
        cam = cls(model, width, height, np.asarray(params, dtype=np.float64))
        if pixel_center:
            p = cam.params.copy()
            c = [1, 2] if PARAM_NAMES[model][0] == "f" else [2, 3]
            p[c] -= pixel_center
            cam = cls(model, width, height, p)
        return cam

    @classmethod
    def from_ros_camera_info(cls, msg: Any, rectified: bool = False) -> "Camera":
        """From a ``sensor_msgs/CameraInfo`` (a message object or a dict with ``width``,
        ``height``, ``K``/``k``, ``D``/``d``, ``distortion_model``, ``P``/``p``).

        ``rectified=False``: the camera of the raw ``image_raw`` topic (K and D).
        ``rectified=True``: the camera of ``image_rect`` (image_proc's output, undistorted
        and rectified): PINHOLE with P's fx', fy', cx', cy' and no distortion; P's Tx, Ty
        (the stereo baseline of a right camera) are a pose offset, not intrinsics, and are
        ignored here. ROS pixel coordinates have the top-left pixel's centre at (0, 0), like
        this project's, so no shift."""

        def get(*names, default=None):
            for n in names:
                if isinstance(msg, Mapping) and n in msg:
                    return msg[n]
                if not isinstance(msg, Mapping) and hasattr(msg, n):
                    return getattr(msg, n)
            return default

        if rectified:
            P = np.asarray(get("P", "p", default=()), dtype=np.float64).reshape(-1)
            if P.size != 12:
                raise ValueError(f"CameraInfo P must have 12 entries, got {P.size}")
            if P[0] == 0 or P[5] == 0:
                raise ValueError("CameraInfo P is uncalibrated (P[0] or P[5] == 0)")
            if abs(P[1]) > 1e-9:
                raise ValueError("skewed projection (P[1] != 0) is not supported")
            return cls("PINHOLE", get("width"), get("height"), [P[0], P[5], P[2], P[6]])

        K = np.asarray(get("K", "k", default=()), dtype=np.float64).reshape(-1)
        if K.size != 9:
            raise ValueError(f"CameraInfo K must have 9 entries, got {K.size}")
        if K[0] == 0:
            raise ValueError("CameraInfo is uncalibrated (K[0] == 0)")
        D = np.asarray(get("D", "d", default=()), dtype=np.float64).reshape(-1)
        dm = str(get("distortion_model", default="") or "")
        w, h = get("width"), get("height")
        fx, fy, cx, cy = K[0], K[4], K[2], K[5]
        if abs(K[1]) > 1e-9:
            raise ValueError("skewed intrinsics (K[1] != 0) are not supported")
        if D.size == 0 or not np.any(D):
            return cls("PINHOLE", w, h, [fx, fy, cx, cy])
        if dm in ("plumb_bob", "rational_polynomial"):
            d = np.zeros(8)
            d[: min(D.size, 8)] = D[:8]
            k1, k2, t1, t2, k3, k4, k5, k6 = d
            if not np.any([k3, k4, k5, k6]):
                return cls("OPENCV", w, h, [fx, fy, cx, cy, k1, k2, t1, t2])
            return cls("FULL_OPENCV", w, h, [fx, fy, cx, cy, k1, k2, t1, t2, k3, k4, k5, k6])
        if dm in ("equidistant", "fisheye"):
            if D.size != 4:
                raise ValueError(f"equidistant distortion needs 4 coefficients, got {D.size}")
            return cls("OPENCV_FISHEYE", w, h, [fx, fy, cx, cy, *D])
        raise ValueError(
            f"unsupported distortion_model {dm!r}; valid: plumb_bob, rational_polynomial, equidistant"
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Camera":
        """From the wire/JSON form ``{"model", "width", "height", "params"}``."""
        missing = {"model", "width", "height", "params"} - set(d)
        if missing:
            raise ValueError(f"camera is missing {sorted(missing)}")
        return cls(str(d["model"]), d["width"], d["height"], d["params"])

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "width": self.width,
            "height": self.height,
            "params": [float(x) for x in self.params],
        }

    def to_ros_camera_info(self) -> dict[str, Any]:
        fx, fy, cx, cy, d = _unpack(self.model, self.params)
        if self.model == "OPENCV_FISHEYE":
            dm, D = "equidistant", list(map(float, d))
        else:
            k1, k2, k3, k4, k5, k6, p1, p2 = map(float, d)
            if self.model == "FULL_OPENCV":
                dm, D = "rational_polynomial", [k1, k2, p1, p2, k3, k4, k5, k6]
            else:
                dm, D = "plumb_bob", [k1, k2, p1, p2, 0.0]
        K = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
        P = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        return {
            "width": self.width, "height": self.height, "distortion_model": dm,
            "D": D, "K": [float(x) for x in K], "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            "P": [float(x) for x in P],
        }

    # ----------------------------------------------------------------- properties
    @property
    def fx(self) -> float:
        return float(_unpack(self.model, self.params)[0])

    @property
    def fy(self) -> float:
        return float(_unpack(self.model, self.params)[1])

    @property
    def c(self) -> np.ndarray:
        fx, fy, cx, cy, _ = _unpack(self.model, self.params)
        return np.array([cx, cy])

    @property
    def K(self) -> np.ndarray:
        fx, fy, cx, cy, _ = _unpack(self.model, self.params)
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])

    @property
    def is_pinhole(self) -> bool:
        _, _, _, _, d = _unpack(self.model, self.params)
        return not np.any(d)

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    # ----------------------------------------------------------------- projection
    def _distort(self, x, y):
        _, _, _, _, d = _unpack(self.model, self.params)
        if self.model == "OPENCV_FISHEYE":
            return _distort_fisheye(x, y, d)
        return _distort_radial(x, y, d)

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points (N, 3) -> pixels (N, 2) float64 and a validity mask
        (N,) bool: in front of the camera and inside the image ([-0.5, W - 0.5) x [-0.5, H - 0.5))."""
        p = _check_points(points_cam)
        uv, in_front = self._project(p)
        return uv, in_front & self.in_image(uv)

    def _project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fx, fy, cx, cy, _ = _unpack(self.model, self.params)
        z = p[:, 2]
        in_front = z > MIN_DEPTH
        zs = np.where(in_front, z, 1.0)
        xd, yd, _ = self._distort(p[:, 0] / zs, p[:, 1] / zs)
        return np.stack([fx * xd + cx, fy * yd + cy], -1), in_front

    def project_with_jacobian(self, points_cam: np.ndarray):
        """-> uv (N, 2), valid (N,), J (N, 2, 3) = d uv / d point (for points in front)."""
        p = _check_points(points_cam)
        fx, fy, cx, cy, _ = _unpack(self.model, self.params)
        z = p[:, 2]
        in_front = z > MIN_DEPTH
        zs = np.where(in_front, z, 1.0)
        x, y = p[:, 0] / zs, p[:, 1] / zs
        xd, yd, (j00, j01, j10, j11) = self._distort(x, y)
        uv = np.stack([fx * xd + cx, fy * yd + cy], -1)
        # d(x, y)/d(point) = [[1/z, 0, -x/z], [0, 1/z, -y/z]]
        iz = 1.0 / zs
        J = np.empty((len(p), 2, 3))
        J[:, 0, 0] = fx * j00 * iz
        J[:, 0, 1] = fx * j01 * iz
        J[:, 0, 2] = -fx * (j00 * x + j01 * y) * iz
        J[:, 1, 0] = fy * j10 * iz
        J[:, 1, 1] = fy * j11 * iz
        J[:, 1, 2] = -fy * (j10 * x + j11 * y) * iz
        return uv, in_front & self.in_image(uv), J

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N, 2) pixels -> (N,) bool: at least ``margin`` pixels inside the image borders."""
        uv = np.asarray(uv, dtype=np.float64)
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] < self.width - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] < self.height - 0.5 - margin)
        )

    def unproject(self, uv: np.ndarray, iterations: int = 30) -> np.ndarray:
        """Pixels (N, 2) -> rays (N, 3) float64 in the camera frame with z = 1
        (undistortion by Newton's method on the distortion model)."""
        uv = np.asarray(uv, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv must be (N, 2), got {uv.shape}")
        fx, fy, cx, cy, d = _unpack(self.model, self.params)
        xd = (uv[:, 0] - cx) / fx
        yd = (uv[:, 1] - cy) / fy
        x, y = xd.copy(), yd.copy()
        if np.any(d):
            for _ in range(iterations):
                ex, ey, (j00, j01, j10, j11) = self._distort(x, y)
                ex, ey = ex - xd, ey - yd
                det = j00 * j11 - j01 * j10
                det = np.where(np.abs(det) < 1e-12, 1e-12, det)
                dx = (j11 * ex - j01 * ey) / det
                dy = (-j10 * ex + j00 * ey) / det
                x, y = x - dx, y - dy
                if max(np.abs(dx).max(initial=0), np.abs(dy).max(initial=0)) < 1e-12:
                    break
        return np.stack([x, y, np.ones_like(x)], -1)

    # ----------------------------------------------------------------- resizing
    def scaled(self, sx: float, sy: float | None = None) -> "Camera":
        """The camera of the image resized by (sx, sy): ``u' = sx * (u + 0.5) - 0.5``.

        A one-focal model (SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL) scaled unequally becomes
        its two-focal equivalent (PINHOLE, OPENCV), which projects exactly the same."""
        sy = sx if sy is None else sy
        if not (np.isfinite(sx) and np.isfinite(sy) and sx > 0 and sy > 0):
            raise ValueError(f"scale factors must be positive and finite, got {sx}, {sy}")
        w, h = round(self.width * sx), round(self.height * sy)
        p = self.params.copy()
        names = PARAM_NAMES[self.model]
        if names[0] == "f" and abs(sx - sy) > 1e-9:
            return self.two_focal_equivalent().scaled(sx, sy)
        if names[0] == "f":
            p[0] *= sx
            p[1] = sx * (p[1] + 0.5) - 0.5
            p[2] = sy * (p[2] + 0.5) - 0.5
        else:
            p[0] *= sx
            p[1] *= sy
            p[2] = sx * (p[2] + 0.5) - 0.5
            p[3] = sy * (p[3] + 0.5) - 0.5
        return Camera(self.model, w, h, p)

    def resized(self, width: int, height: int) -> "Camera":
        """The camera of the image resized to exactly (width, height) pixels."""
        return self.scaled(width / self.width, height / self.height)

    def two_focal_equivalent(self) -> "Camera":
        """The same camera in a model with fx and fy (PINHOLE for SIMPLE_PINHOLE, OPENCV for
        SIMPLE_RADIAL and RADIAL); a two-focal camera is returned as it is."""
        if PARAM_NAMES[self.model][0] != "f":
            return self
        f, cx, cy, *k = (float(x) for x in self.params)
        if self.model == "SIMPLE_PINHOLE":
            return Camera("PINHOLE", self.width, self.height, [f, f, cx, cy])
        k1, k2 = (k + [0.0])[:2]
        return Camera("OPENCV", self.width, self.height, [f, f, cx, cy, k1, k2, 0.0, 0.0])

    def pinhole_equivalent(self) -> "Camera":
        """The PINHOLE camera with the same size, focal lengths and principal point."""
        fx, fy, cx, cy, _ = _unpack(self.model, self.params)
        return Camera.pinhole(self.width, self.height, fx, fy, cx, cy)

    def undistort_image(self, image: np.ndarray, target: "Camera | None" = None):
        """Resample an (H, W[, C]) image of this camera into a pinhole camera (by default the
        pinhole equivalent). Returns (image, target camera). Needs OpenCV."""
        import cv2  # heavy: only here

        target = target or self.pinhole_equivalent()
        if not target.is_pinhole:
            raise ValueError("undistortion target must be a pinhole camera")
        if image.shape[:2] != (self.height, self.width):
            raise ValueError(
                f"image is {image.shape[1]}x{image.shape[0]}, camera is {self.width}x{self.height}"
            )
        u, v = np.meshgrid(np.arange(target.width), np.arange(target.height))
        rays = target.unproject(np.stack([u.ravel(), v.ravel()], -1))
        uv, _ = self._project(rays)
        mx = uv[:, 0].reshape(target.height, target.width).astype(np.float32)
        my = uv[:, 1].reshape(target.height, target.width).astype(np.float32)
        out = cv2.remap(image, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return out, target

    def __repr__(self) -> str:
        ps = ", ".join(f"{x:.4g}" for x in self.params)
        return f"Camera({self.model}, {self.width}x{self.height}, [{ps}])"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.model == other.model and self.width == other.width
            and self.height == other.height and np.array_equal(self.params, other.params)
        )

    def __hash__(self) -> int:
        return hash((self.model, self.width, self.height, self.params.tobytes()))
