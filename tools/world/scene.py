"""A textured, lit triangle scene rendered by CPU ray casting (open3d RaycastingScene).

Saved layout (``OUT/scene/``):

- ``mesh.ply``          the geometry (world frame, metres, z up), the ground truth;
- ``atlas.png``         the texture atlas: K square tiles stacked vertically ((K*S) x S RGB);
- ``tri_uv.npy``        (T, 3, 2) float32 texture coordinates of each triangle corner, in tile
                        units (1.0 = one repeat; lookup wraps inside the tile);
- ``tri_material.npy``  (T,) int32 material of each triangle;
- ``tri_object.npy``    (T,) int32 object of each triangle (names in ``scene.json``);
- ``lightmap.npy``      (S, 3) float16 baked irradiance, ``lightmap_n.npy`` (T,) int32 its grid
                        steps per triangle (see ``cloudvision_vps.world.lightmap``);
- ``scene.json``        materials (tile, gain, texels_per_m), lights, ambient, objects.

Rendering: one ray per pixel through ``Camera.unproject`` (any camera model); the hit
triangle's barycentric coordinates interpolate its uv; trilinear mip-mapped texture lookup;
Lambertian shading by point lights with shadows plus an ambient term, baked once per scene into
a per-triangle lightmap (``lightmap.py``); display gamma 2.2.
Depth is the z coordinate in the camera frame (metres, 0 where no hit).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from .textures import TextureSampler

log = logging.getLogger(__name__)
SHADOW_EPS = 2e-3
LIGHT_RADIUS = 7.5      # m: lights reach no further (windowed inverse-square falloff)


class Scene:
    """Geometry + materials + lights. Build once, render many views (not thread-safe)."""

    def __init__(self, vertices, triangles, tri_uv, tri_material, atlas, mat_tile, mat_gain,
                 mat_texels_per_m, light_pos, light_color, ambient=0.12, tri_object=None,
                 object_names=None, lightmap=None, lightmap_n=None):
        self.vertices = np.ascontiguousarray(vertices, np.float32)
        self.triangles = np.ascontiguousarray(triangles, np.int32)
        T = len(self.triangles)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got {self.vertices.shape}")
        if self.triangles.shape != (T, 3) or T == 0:
            raise ValueError(f"triangles must be (T, 3) with T > 0, got {self.triangles.shape}")
        self.tri_uv = np.asarray(tri_uv, np.float32)
        self.tri_material = np.asarray(tri_material, np.int32)
        if self.tri_uv.shape != (T, 3, 2) or self.tri_material.shape != (T,):
            raise ValueError(f"tri_uv must be ({T}, 3, 2) and tri_material ({T},), got "
                             f"{self.tri_uv.shape} and {self.tri_material.shape}")
        self.atlas = np.asarray(atlas, np.uint8)
        self.mat_tile = np.asarray(mat_tile, np.int32)
        self.mat_gain = np.asarray(mat_gain, np.float32).reshape(-1, 3)
        self.mat_texels_per_m = np.asarray(mat_texels_per_m, np.float32)
        M = len(self.mat_tile)
        if self.tri_material.max() >= M or self.mat_tile.max() >= len(self.atlas):
            raise ValueError("material or tile index out of range")
        self.light_pos = np.asarray(light_pos, np.float64).reshape(-1, 3)
        self.light_color = np.asarray(light_color, np.float64).reshape(-1, 3)
        self.ambient = float(ambient)
        self.tri_object = None if tri_object is None else np.asarray(tri_object, np.int32)
        self.object_names = list(object_names or [])
        self.lightmap = None if lightmap is None else np.asarray(lightmap, np.float32)
        self.lightmap_n = None if lightmap_n is None else np.asarray(lightmap_n, np.int64)
        if self.lightmap is not None:
            from .lightmap import offsets

            if self.lightmap_n is None or self.lightmap_n.shape != (T,) or \
                    self.lightmap.shape != (offsets(self.lightmap_n)[-1], 3):
                raise ValueError("lightmap does not match the triangles / lightmap_n")
        self._rc = None
        self._sampler = None
        self._rays: dict = {}

    # ------------------------------------------------------------------ ray casting
    @property
    def raycaster(self):
        if self._rc is None:
            import open3d as o3d

            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.triangles.astype(np.uint32)))
            self._rc = rc
        return self._rc

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """origins, dirs (N, 3) (dirs need not be unit) -> ``t`` (N,) float64 in units of the
        direction length (inf: no hit), ``tri`` (N,) int64 (-1: no hit), ``bary`` (N, 2) float32,
        ``normal`` (N, 3) float32 unit geometric normals."""
        return cast_rays(self.raycaster, origins, dirs)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N,) float64 distance to the nearest surface."""
        import open3d as o3d

        p = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
        return self.raycaster.compute_distance(o3d.core.Tensor(p)).numpy().astype(np.float64)

    # ------------------------------------------------------------------ shading
    @property
    def sampler(self) -> TextureSampler:
        if self._sampler is None:
            self._sampler = TextureSampler(self.atlas)
        return self._sampler

    def albedo(self, tri: np.ndarray, bary: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
        """Linear albedo (N, 3) float32 at hits (tri (N,) valid ids, bary (N, 2)); the pixel
        ``footprint_m`` (N,) (metres on the surface) selects the mip level."""
        uv3 = np.take(self.tri_uv.reshape(-1, 6), tri, axis=0)      # (N, 6): 3 corners x (u, v)
        a, b = bary[:, 0:1], bary[:, 1:2]
        uv = (1 - a - b) * uv3[:, 0:2] + a * uv3[:, 2:4] + b * uv3[:, 4:6]
        mat = np.take(self.tri_material, tri)
        texels = None if footprint_m is None else footprint_m * np.take(self.mat_texels_per_m, mat)
        return self.sampler.sample(np.take(self.mat_tile, mat), uv[:, 0], uv[:, 1], texels) * \
            np.take(self.mat_gain, mat, axis=0)

    def irradiance(self, points: np.ndarray, normals: np.ndarray, shadows: bool = True,
                   light_gain: np.ndarray | None = None) -> np.ndarray:
        """Irradiance (N, 3) float32 at surface ``points`` (N, 3) with unit ``normals`` (N, 3)
        facing the viewer: ambient + point lights (inverse-square falloff windowed to zero at
        ``LIGHT_RADIUS``, cosine law, hard shadows by occlusion rays)."""
        import open3d as o3d

        pts = np.asarray(points, np.float32)
        nrm = np.asarray(normals, np.float32)
        E = np.full((len(pts), 3), self.ambient, np.float32)
        gains = np.ones(len(self.light_pos)) if light_gain is None else np.asarray(light_gain, float)
        R2 = np.float32(LIGHT_RADIUS ** 2)
        if len(pts) == 0:
            return E
        lo, hi = pts.min(0) - LIGHT_RADIUS, pts.max(0) + LIGHT_RADIUS
        p2 = np.einsum("ij,ij->i", pts, pts)
        for L, col, g in zip(self.light_pos.astype(np.float32), self.light_color, gains):
            if g <= 0 or np.any(L < lo) or np.any(L > hi):
                continue                                 # off or out of reach of every point
            d2 = p2 - 2.0 * (pts @ L) + np.float32(L @ L)
            near = np.nonzero(d2 < R2)[0]
            if len(near) == 0:
                continue
            v = L[None] - pts[near]
            d2 = np.einsum("ij,ij->i", v, v)
            cos = np.einsum("ij,ij->i", v, nrm[near]) / np.sqrt(d2)
            window = np.square(np.clip(1.0 - np.square(d2 / R2), 0.0, 1.0))
            w = np.float32(g) * np.clip(cos, 0, None) * window / (d2 + np.float32(0.25))
            lit = w > 1e-3
            idx, w = near[lit], w[lit]
            if shadows and len(idx):
                o = pts[idx] + nrm[idx] * np.float32(SHADOW_EPS)
                rays = np.ascontiguousarray(np.concatenate([o, L[None] - o], 1), np.float32)
                occ = self.raycaster.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=0.999).numpy()
                idx, w = idx[~occ], w[~occ]
            E[idx] += w[:, None] * col[None, :].astype(np.float32)
        return E

    def bake(self, shadows: bool = True, chunk: int = 400_000) -> None:
        """Bake the lighting (irradiance with hard shadows) into the per-triangle lightmap."""
        from .lightmap import resolution, sample_points

        n = resolution(self.vertices, self.triangles)
        pts, nrm = sample_points(self.vertices, self.triangles, n)
        E = np.empty((len(pts), 3), np.float32)
        for a in range(0, len(pts), chunk):
            E[a:a + chunk] = self.irradiance(pts[a:a + chunk], nrm[a:a + chunk], shadows)
        # store at the precision it is saved with, so fresh and reloaded scenes render alike
        self.lightmap, self.lightmap_n = E.astype(np.float16).astype(np.float32), n
        log.info("baked lighting: %d samples, %d lights", len(pts), len(self.light_pos))

    def shading(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """Irradiance (N, 3) float32 at hits from the baked lightmap (baked on first use)."""
        from .lightmap import lookup, offsets

        if self.lightmap is None:
            self.bake()
        if getattr(self, "_lm_off", None) is None or len(self._lm_off) != len(self.lightmap_n) + 1:
            self._lm_off = offsets(self.lightmap_n)
        return lookup(self.lightmap, self._lm_off, self.lightmap_n, tri, bary)

    # ------------------------------------------------------------------ rendering
    def _camera_rays(self, camera: Camera) -> np.ndarray:
        key = (camera.model, camera.width, camera.height, camera.params.tobytes())
        if key not in self._rays:
            u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
            rays = camera.unproject(np.stack([u.ravel(), v.ravel()], -1).astype(np.float64))
            self._rays = {key: np.ascontiguousarray(rays.T, np.float32)}       # (3, N)
        return self._rays[key]

    def _world_dirs(self, camera: Camera, R_world_cam: np.ndarray) -> np.ndarray:
        """(N, 3) float32 ray directions in the world frame, camera-frame z = 1 (no BLAS:
        three fused multiply-adds are faster and thread-free)."""
        r = self._camera_rays(camera)
        R = R_world_cam.astype(np.float32)
        out = np.empty((r.shape[1], 3), np.float32)
        for i in range(3):
            out[:, i] = R[i, 0] * r[0] + R[i, 1] * r[1] + R[i, 2] * r[2]
        return out

    def render_linear(self, camera: Camera, T_world_cam: Pose) -> tuple[np.ndarray, np.ndarray]:
        """-> radiance (H, W, 3) float32 (linear, ~[0, 1]) and depth (H, W) float32 metres."""
        if not isinstance(camera, Camera) or not isinstance(T_world_cam, Pose):
            raise TypeError("render needs a Camera and a Pose T_world_cam")
        dirs = self._world_dirs(camera, T_world_cam.R)             # camera z = 1
        hit = self.cast(T_world_cam.t[None], dirs)
        ok = hit["tri"] >= 0
        H, W = camera.height, camera.width
        depth = np.zeros(H * W, np.float32)
        depth[ok] = hit["t"][ok]                                   # t in units of |dir| = z depth
        rad = np.zeros((H * W, 3), np.float32)
        if np.any(ok):
            idx = np.nonzero(ok)[0]
            d = dirs[idx]
            t = hit["t"][idx].astype(np.float32)
            dn = np.sqrt(np.einsum("ij,ij->i", d, d))
            n = hit["normal"][idx].astype(np.float32)
            cosv = np.einsum("ij,ij->i", n, d) / dn
            f = 0.5 * (camera.fx + camera.fy)
            footprint = t * dn / np.float32(f) / np.maximum(np.abs(cosv), 0.2)  # m per pixel
            tri, bary = hit["tri"][idx], hit["bary"][idx]
            rad[idx] = self.albedo(tri, bary, footprint) * self.shading(tri, bary)
        return rad.reshape(H, W, 3), depth.reshape(H, W)

    def render(self, camera: Camera, T_world_cam: Pose, exposure: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """-> rgb (H, W, 3) uint8 (noise-free) and depth (H, W) float32 metres (0: no hit)."""
        rad, depth = self.render_linear(camera, T_world_cam)
        return to_srgb8(rad * exposure), depth

    def render_depth(self, camera: Camera, T_world_cam: Pose) -> np.ndarray:
        """-> depth (H, W) float32: z in the camera frame, metres, 0 where no hit."""
        hit = self.cast(T_world_cam.t[None], self._world_dirs(camera, T_world_cam.R))
        t = np.where(hit["tri"] >= 0, hit["t"], 0.0)
        return t.astype(np.float32).reshape(camera.height, camera.width)

    # ------------------------------------------------------------------ persistence
    def save(self, folder: Path) -> Path:
        import cv2

        from .mesh import write_ply

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_ply(folder / "mesh.ply", self.vertices, self.triangles)
        K, S = self.atlas.shape[:2]
        cv2.imwrite(str(folder / "atlas.png"), self.atlas.reshape(K * S, S, 3)[..., ::-1])
        np.save(folder / "tri_uv.npy", self.tri_uv)
        np.save(folder / "tri_material.npy", self.tri_material)
        if self.tri_object is not None:
            np.save(folder / "tri_object.npy", self.tri_object)
        if self.lightmap is None:
            self.bake()
        np.save(folder / "lightmap.npy", self.lightmap.astype(np.float16))
        np.save(folder / "lightmap_n.npy", self.lightmap_n.astype(np.int32))
        meta = {
            "atlas_tile_size": int(S), "atlas_tiles": int(K), "ambient": self.ambient,
            "materials": [{"tile": int(t), "gain": [round(float(x), 6) for x in g],
                           "texels_per_m": round(float(p), 6)}
                          for t, g, p in zip(self.mat_tile, self.mat_gain, self.mat_texels_per_m)],
            "lights": [{"position": [float(x) for x in p], "color": [float(x) for x in c]}
                       for p, c in zip(self.light_pos, self.light_color)],
            "objects": self.object_names,
        }
        (folder / "scene.json").write_text(json.dumps(meta, indent=1) + "\n")
        return folder

    @classmethod
    def load(cls, folder: Path) -> "Scene":
        import cv2

        folder = Path(folder)
        meta_path = folder / "scene.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"{meta_path}: missing (not a cloudvision world scene folder)")
        meta = json.loads(meta_path.read_text())
        V, F = read_ply(folder / "mesh.ply")
        img = cv2.imread(str(folder / "atlas.png"), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{folder / 'atlas.png'}: cannot read the texture atlas")
        S = int(meta["atlas_tile_size"])
        if img.shape[1] != S or img.shape[0] % S:
            raise ValueError(f"{folder / 'atlas.png'}: size {img.shape[1]}x{img.shape[0]} is not "
                             f"a stack of {S}x{S} tiles")
        atlas = img[..., ::-1].reshape(-1, S, S, 3)
        mats = meta["materials"]
        obj_path = folder / "tri_object.npy"
        return cls(
            V, F, np.load(folder / "tri_uv.npy"), np.load(folder / "tri_material.npy"), atlas,
            [m["tile"] for m in mats], [m["gain"] for m in mats], [m["texels_per_m"] for m in mats],
            [lt["position"] for lt in meta["lights"]], [lt["color"] for lt in meta["lights"]],
            meta.get("ambient", 0.12),
            np.load(obj_path) if obj_path.is_file() else None, meta.get("objects"),
            *((np.load(folder / "lightmap.npy").astype(np.float32), np.load(folder / "lightmap_n.npy"))
              if (folder / "lightmap.npy").is_file() else (None, None)),
        )


def cast_rays(raycaster, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
    """``Scene.cast`` on an open3d ``RaycastingScene`` (see there for the outputs)."""
    import open3d as o3d

    o = np.asarray(origins, np.float32).reshape(-1, 3)
    d = np.asarray(dirs, np.float32).reshape(-1, 3)
    if len(o) == 1 and len(d) > 1:
        o = np.broadcast_to(o, d.shape)
    rays = np.ascontiguousarray(np.concatenate([o, d], 1), np.float32)
    r = raycaster.cast_rays(o3d.core.Tensor(rays))
    t = r["t_hit"].numpy().astype(np.float64)
    tri = r["primitive_ids"].numpy().astype(np.int64)
    hit = np.isfinite(t)
    tri[~hit] = -1
    return {"t": t, "tri": tri, "bary": r["primitive_uvs"].numpy(),
            "normal": r["primitive_normals"].numpy()}


def to_srgb8(radiance: np.ndarray) -> np.ndarray:
    """Linear radiance (..., 3) -> display uint8 (gamma 2.2, clipped)."""
    return (np.clip(radiance, 0.0, 1.0) ** (1 / 2.2) * 255.0 + 0.5).astype(np.uint8)


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read the binary PLY written by ``mesh.write_ply`` -> vertices (V, 3) float32,
    triangles (T, 3) int32 (other PLY files: use open3d)."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    nv = nf = None
    for line in header:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            nv = int(parts[2])
        elif parts[:2] == ["element", "face"]:
            nf = int(parts[2])
    if "format binary_little_endian 1.0" not in header or nv is None or nf is None:
        raise ValueError(f"{path}: expected the binary PLY written by cloudvision_vps.world")
    off = end + len(b"end_header\n")
    V = np.frombuffer(data, "<f4", nv * 3, off).reshape(nv, 3).astype(np.float32)
    rec = np.frombuffer(data, [("n", "u1"), ("i", "<i4", (3,))], nf, off + nv * 12)
    if np.any(rec["n"] != 3):
        raise ValueError(f"{path}: only triangle faces are supported")
    return V, rec["i"].astype(np.int32)
