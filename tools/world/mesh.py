"""Layout primitives -> one textured triangle mesh, and a deterministic binary PLY writer.

Every triangle carries its own texture coordinates ``tri_uv`` (T, 3, 2) in tile units (1.0 =
one repeat of the material's tile) and a material index ``tri_material`` (T,). Each primitive
gets its own material (tile + colour gain + uv offset), so neighbouring surfaces differ.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .layout import Box, Cylinder, Layout
from .textures import pick_material


@dataclass
class MeshData:
    vertices: np.ndarray      # (V, 3) float32, world frame, metres
    triangles: np.ndarray     # (T, 3) int32, counter-clockwise seen from outside
    tri_uv: np.ndarray        # (T, 3, 2) float32, tile units
    tri_material: np.ndarray  # (T,) int32
    mat_tile: np.ndarray      # (M,) int32 atlas tile of each material
    mat_gain: np.ndarray      # (M, 3) float32 colour gain
    mat_texels_per_m: np.ndarray  # (M,) float32 level-0 texels per metre (for mip selection)
    tri_object: np.ndarray    # (T,) int32 index into ``object_names``
    object_names: list[str]


def _rotz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _quad(p0, p1, p2, p3, uv):
    """Two triangles of the quad p0 p1 p2 p3 (counter-clockwise seen from outside)."""
    return [(p0, p1, p2, uv[0], uv[1], uv[2]), (p0, p2, p3, uv[0], uv[2], uv[3])]


def _box_faces(b: Box, off: np.ndarray):
    """-> list of (p0, p1, p2, uv0, uv1, uv2) in world coordinates."""
    hx, hy, hz = np.asarray(b.size, float) / 2
    R, c = _rotz(b.yaw), np.asarray(b.center, float)
    tris = []
    # (normal axis, sign): the face's right and up directions as seen from outside
    for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)):
        n = np.zeros(3)
        n[axis] = sign
        if axis == 2:
            right, up = np.array([1.0, 0, 0]), np.array([0, sign * 1.0, 0])
        else:
            up = np.array([0, 0, 1.0])
            right = np.cross(up, n)
        h = np.array([hx, hy, hz])
        er, eu = float(np.abs(right) @ h), float(np.abs(up) @ h)
        ctr = n * h
        corners = [ctr - right * er - up * eu, ctr + right * er - up * eu,
                   ctr + right * er + up * eu, ctr - right * er + up * eu]
        if b.fit:
            uv = [(0, 1), (1, 1), (1, 0), (0, 0)]
        else:
            # planar mapping in metres (v grows downwards like image rows), randomly shifted
            uv = [(sr * er / b.tile + off[0], -su * eu / b.tile + off[1])
                  for sr, su in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        pts = [R @ p + c for p in corners]
        tris += _quad(*pts, np.asarray(uv, float))
    return tris


def _cylinder_faces(cy: Cylinder, off: np.ndarray):
    n = cy.segments
    th = np.linspace(0, 2 * np.pi, n + 1)
    cx, cyy = cy.center
    r = cy.radius
    tris = []
    for i in range(n):
        a, b = th[i], th[i + 1]
        p = [np.array([cx + r * np.cos(t), cyy + r * np.sin(t), z]) for t, z in
             ((a, cy.z0), (b, cy.z0), (b, cy.z1), (a, cy.z1))]
        ua, ub = a * r / cy.tile + off[0], b * r / cy.tile + off[0]
        v0, v1 = -cy.z0 / cy.tile + off[1], -cy.z1 / cy.tile + off[1]
        tris += _quad(*p, np.array([(ua, v0), (ub, v0), (ub, v1), (ua, v1)]))
        for z, flip in ((cy.z1, False), (cy.z0, True)):
            c = np.array([cx, cyy, z])
            q0 = np.array([cx + r * np.cos(a), cyy + r * np.sin(a), z])
            q1 = np.array([cx + r * np.cos(b), cyy + r * np.sin(b), z])
            uvs = [(pt[0] / cy.tile + off[0], pt[1] / cy.tile + off[1]) for pt in (c, q0, q1)]
            if flip:
                tris.append((c, q1, q0, np.array(uvs[0]), np.array(uvs[2]), np.array(uvs[1])))
            else:
                tris.append((c, q0, q1, np.array(uvs[0]), np.array(uvs[1]), np.array(uvs[2])))
    return tris


def build_mesh(layout: Layout, atlas_info: list[dict], atlas_size: int,
               rng: np.random.Generator) -> MeshData:
    """Triangulate every primitive of ``layout``; ``rng`` picks materials and uv offsets
    (drawn in primitive order, so the same layout and seed give the same mesh)."""
    verts, uvs, mats, objs = [], [], [], []
    mat_tile, mat_gain, mat_tpm, names = [], [], [], []
    prims = [(b, _box_faces) for b in layout.boxes] + [(c, _cylinder_faces) for c in layout.cylinders]
    for prim, faces in prims:
        tile, gain = pick_material(rng, atlas_info, prim.surface)
        off = rng.uniform(0, 1, size=2)
        m = len(mat_tile)
        mat_tile.append(tile)
        mat_gain.append(gain)
        if getattr(prim, "fit", False):
            extent = float(min(d for d in prim.size if d > 0.05))
        else:
            extent = prim.tile
        mat_tpm.append(atlas_size / extent)
        o = len(names)
        names.append(prim.name or f"{type(prim).__name__.lower()}{o}")
        for p0, p1, p2, t0, t1, t2 in faces(prim, off):
            verts.append((p0, p1, p2))
            uvs.append((t0, t1, t2))
            mats.append(m)
            objs.append(o)
    V = np.asarray(verts, np.float64).reshape(-1, 3)
    T = np.arange(len(V), dtype=np.int32).reshape(-1, 3)
    return MeshData(
        vertices=V.astype(np.float32), triangles=T,
        tri_uv=np.asarray(uvs, np.float32).reshape(-1, 3, 2),
        tri_material=np.asarray(mats, np.int32), mat_tile=np.asarray(mat_tile, np.int32),
        mat_gain=np.asarray(mat_gain, np.float32).reshape(-1, 3),
        mat_texels_per_m=np.asarray(mat_tpm, np.float32),
        tri_object=np.asarray(objs, np.int32), object_names=names,
    )


def write_ply(path: Path, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """Binary little-endian PLY: vertices (V, 3) float32, faces (T, 3) int32. Byte-identical
    for identical inputs (no timestamps)."""
    V = np.ascontiguousarray(vertices, dtype="<f4")
    F = np.asarray(triangles, dtype="<i4")
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"need vertices (V, 3) and triangles (T, 3), got {V.shape} and {F.shape}")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment cloudvision synthetic world, world frame, "
        f"metres, z up\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    face_rec = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["i"] = F
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(V.tobytes())
        f.write(face_rec.tobytes())
