"""Objects that move while a run records: carts in slow traffic with the scout, people crossing
or coming the other way, and a ``MovingScene`` that renders them with the static site.

A mover is a rigid box or vertical cylinder (its own mesh in a local frame: x forward, z up,
standing on the floor at z = 0) with a pose at every frame time of ONE run. Kinds:

- ``with``: follows the run's path at a fixed arc offset (ahead / behind / beside) and lateral
  offset, at the run's own speed -- it never moves relative to the sensor, like a truck beside
  the scout in a traffic queue (the hard case for ray carving);
- ``oncoming``: walks along the path against the run's direction at a constant speed;
- ``crossing``: paces across the path (triangle wave of the lateral offset) at one arc position,
  timed so that it is at the far side when the run passes that place.

``MovingScene`` = the static ``Scene`` + the movers: ``set_time(i)`` places the movers at frame
``i``; ``cast`` returns the nearest hit of the static site (its own BVH, built once) and of the
movers (a small BVH rebuilt per frame); triangle ids ``>= num_static`` are mover triangles, so
the labels of a LiDAR return are ``tri >= num_static`` and its mover ``mover_of(tri)``.
Mover triangles are lit once at their mid-run pose (baked, no shadows on them); the static
site's lightmap is baked without the movers (they cast no shadows).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Pose

from .layout import Box, Cylinder, Layout
from .scene import Scene, cast_rays
from .trajectory import LoopPath, rot_zyx

#: SemanticKITTI label ids (``labels/NNNNNN.label``: uint32, semantic id in the low 16 bits,
#: instance id in the high 16 bits); static points are 0 ("unlabeled", instance 0).
LABEL_STATIC = 0
LABEL_MOVING = {"cart": 258, "person": 254}     # moving-truck, moving-person

SHAPES = {   # kind -> (shape, size): box (length x width x height) or cylinder (radius, height)
    "cart": ("box", (1.3, 0.65, 1.25)),
    "person": ("cylinder", (0.22, 1.75)),
}


@dataclass(frozen=True)
class MoverSpec:
    name: str
    shape: str              # "cart" | "person"
    motion: str             # "with" | "oncoming" | "crossing"
    arc: float              # m: arc offset from the run (with), start arc (oncoming), place (crossing)
    lateral: float          # m, left positive: offset (with, oncoming) or amplitude (crossing)
    speed: float = 0.0      # m/s (oncoming, crossing)


def mover_poses(spec: MoverSpec, path: LoopPath, s_run: np.ndarray, lateral_run: np.ndarray,
                t: np.ndarray) -> list[Pose]:
    """T_world_mover at every frame of a run at arc lengths ``s_run`` (n,) with the run's own
    lateral offsets ``lateral_run`` (n,) and times ``t`` (n,)."""
    n = len(t)
    if spec.motion == "with":
        s = s_run + spec.arc
        lat = lateral_run + spec.lateral
        turn = 0.0
    elif spec.motion == "oncoming":
        s = spec.arc - spec.speed * t
        lat = np.full(n, spec.lateral)
        turn = np.pi
    elif spec.motion == "crossing":
        s = np.full(n, spec.arc)
        # triangle wave in [-A, A] at ``speed``, phased so that the mover is at the side
        # opposite to the run when the run passes the crossing (closest approach)
        A = abs(spec.lateral)
        k = int(np.argmin(np.abs(np.mod(s_run - spec.arc + path.length / 2, path.length) - path.length / 2)))
        far = -np.sign(lateral_run[k]) if abs(lateral_run[k]) > 1e-6 else np.sign(spec.lateral)
        period = 4.0 * A / max(spec.speed, 1e-6)
        phase = (t - t[k]) / period + (0.5 if far > 0 else 0.0)
        tri = 4.0 * np.abs(np.mod(phase, 1.0) - 0.5) - 1.0          # +1 at phase 0 / 1, -1 at 0.5
        lat = -A * tri
        turn = np.pi / 2 * np.sign(np.gradient(lat) + 1e-12)
    else:
        raise ValueError(f"unknown motion {spec.motion!r}")
    xy, head, _ = path.at(s)
    left = np.stack([-np.sin(head), np.cos(head)], -1)
    xy = xy + left * lat[:, None]
    yaw = head + turn
    return [Pose(rot_zyx(float(a), 0.0, 0.0), np.array([x, y, 0.0])) for (x, y), a in zip(xy, np.broadcast_to(yaw, (n,)))]


def mover_layout(specs: list[MoverSpec]) -> Layout:
    """The movers' primitives in their local frames (for ``mesh.build_mesh``)."""
    boxes, cyls = [], []
    for m in specs:
        shape, size = SHAPES[m.shape]
        if shape == "box":
            L, W, H = size
            boxes.append(Box((0.0, 0.0, 0.12 + (H - 0.12) / 2), (L, W, H - 0.12), "furniture",
                             tile=0.5, name=m.name))
        else:
            r, H = size
            cyls.append(Cylinder((0.0, 0.0), 0.0, H, r, "furniture", tile=0.4, segments=16, name=m.name))
    # boxes first, then cylinders (build_mesh order): remember which primitive is which mover
    return Layout("movers", boxes, cyls, [], np.zeros((3, 2)), 0.0, (0, 0, 0, 0), 0.0)


class MovingScene(Scene):
    """A static ``Scene`` plus movers with per-frame poses (see the module docstring)."""

    def __init__(self, static: Scene, mover_mesh, names: list[str], poses: list[list[Pose]]):
        T0, M0 = len(static.triangles), len(static.mat_tile)
        order = list(mover_mesh.object_names)              # primitive order of the mover mesh
        if sorted(order) != sorted(names):
            raise ValueError("mover mesh and mover names disagree")
        self.num_static = T0
        self.mover_names = order
        self.mover_poses = [poses[names.index(nm)] for nm in order]     # per mover, per frame
        self._local = mover_mesh.vertices.astype(np.float64)
        self._tri_mover = mover_mesh.tri_object.astype(np.int64)       # mover of each mover tri
        self._static = static
        super().__init__(
            np.vstack([static.vertices, mover_mesh.vertices]),
            np.vstack([static.triangles, mover_mesh.triangles + len(static.vertices)]),
            np.concatenate([static.tri_uv, mover_mesh.tri_uv]),
            np.concatenate([static.tri_material, mover_mesh.tri_material + M0]),
            static.atlas, np.concatenate([static.mat_tile, mover_mesh.mat_tile]),
            np.vstack([static.mat_gain, mover_mesh.mat_gain]),
            np.concatenate([static.mat_texels_per_m, mover_mesh.mat_texels_per_m]),
            static.light_pos, static.light_color, static.ambient,
            np.concatenate([static.tri_object if static.tri_object is not None else np.zeros(T0, np.int32),
                            mover_mesh.tri_object + len(static.object_names)]),
            list(static.object_names) + order)
        self._bake_movers()
        self._mover_rc = None
        self.frame = None

    # the static site's BVH (distance queries and the static part of every cast)
    @property
    def raycaster(self):
        return self._static.raycaster

    def _world_vertices(self, frame: int) -> np.ndarray:
        tri_v = self.triangles[self.num_static:] - len(self._static.vertices)     # (Tm, 3)
        V = np.empty_like(self._local)
        for k, poses in enumerate(self.mover_poses):
            T = poses[frame]
            vids = np.unique(tri_v[self._tri_mover == k])
            V[vids] = self._local[vids] @ T.R.T + T.t
        return V

    def _bake_movers(self) -> None:
        """Light each mover once at its mid-run pose (static lights, shadows from the site)."""
        from .lightmap import resolution, sample_points

        mid = len(self.mover_poses[0]) // 2 if self.mover_poses else 0
        tri_v = self.triangles[self.num_static:] - len(self._static.vertices)
        V = self._world_vertices(mid) if self.mover_poses else self._local
        n = resolution(V, tri_v)
        pts, nrm = sample_points(V, tri_v, n)
        E = self._static.irradiance(pts, nrm, shadows=True)
        self.lightmap = np.concatenate([self._static.lightmap, E.astype(np.float16).astype(np.float32)])
        self.lightmap_n = np.concatenate([self._static.lightmap_n, n])
        self._lm_off = None

    def set_time(self, frame: int) -> None:
        """Place the movers at frame ``frame`` of the run."""
        import open3d as o3d

        if self.frame == frame:
            return
        V = self._world_vertices(frame).astype(np.float32)
        tri_v = (self.triangles[self.num_static:] - len(self._static.vertices)).astype(np.uint32)
        rc = o3d.t.geometry.RaycastingScene()
        rc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(V)), o3d.core.Tensor(np.ascontiguousarray(tri_v)))
        self._mover_rc, self.frame = rc, frame

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        if self._mover_rc is None:
            raise RuntimeError("MovingScene.cast before set_time(frame)")
        hit = self._static.cast(origins, dirs)
        hm = cast_rays(self._mover_rc, origins, dirs)
        closer = hm["t"] < hit["t"]
        for k in ("t", "bary", "normal"):
            hit[k][closer] = hm[k][closer]
        hit["tri"][closer] = hm["tri"][closer] + self.num_static
        return hit

    def mover_of(self, tri: np.ndarray) -> np.ndarray:
        """(N,) mover index of each hit triangle id (-1: the static site or no hit)."""
        tri = np.asarray(tri, np.int64)
        out = np.full(len(tri), -1, np.int64)
        m = tri >= self.num_static
        out[m] = self._tri_mover[tri[m] - self.num_static]
        return out


def scenario_movers(name: str, run: str, path_length: float) -> list[MoverSpec]:
    """The movers of the moving scenarios (``office-moving``, ``small-moving``) for ``run``
    ("scout" or "robot"): different movers at different places in the two runs."""
    L = path_length
    if name == "office-moving":
        if run == "scout":
            return [MoverSpec("cart-ahead", "cart", "with", 3.2, 0.35),
                    MoverSpec("cart-behind", "cart", "with", -3.0, -0.4),
                    MoverSpec("person-beside", "person", "with", 0.3, 0.75),
                    MoverSpec("person-oncoming0", "person", "oncoming", 0.30 * L, -0.8, 1.1),
                    MoverSpec("person-oncoming1", "person", "oncoming", 0.75 * L, 0.8, 0.9),
                    MoverSpec("person-cross0", "person", "crossing", 0.12 * L, 0.85, 1.0),
                    MoverSpec("person-cross1", "person", "crossing", 0.45 * L, 0.85, 1.2),
                    MoverSpec("person-cross2", "person", "crossing", 0.70 * L, 0.85, 0.8)]
        return [MoverSpec("cart-r-ahead", "cart", "with", 4.0, 0.0),
                MoverSpec("person-r-oncoming0", "person", "oncoming", 0.55 * L, 0.0, 1.0),
                MoverSpec("person-r-oncoming1", "person", "oncoming", 0.95 * L, 0.0, 1.2),
                MoverSpec("person-r-cross0", "person", "crossing", 0.25 * L, 0.95, 1.0),
                MoverSpec("person-r-cross1", "person", "crossing", 0.60 * L, 0.95, 1.1)]
    if name == "small-moving":
        if run == "scout":
            return [MoverSpec("cart-ahead", "cart", "with", 2.2, 0.1),
                    MoverSpec("person-beside", "person", "with", 0.0, 0.62),
                    MoverSpec("person-oncoming", "person", "oncoming", 0.5 * L, -0.5, 0.7),
                    MoverSpec("person-cross", "person", "crossing", 0.3 * L, 0.8, 0.9)]
        return [MoverSpec("person-r-oncoming", "person", "oncoming", 0.2 * L, 0.0, 0.8),
                MoverSpec("person-r-cross", "person", "crossing", 0.7 * L, 0.8, 0.9)]
    raise ValueError(f"no movers for scenario {name!r}")


def robot_safe(specs: list[MoverSpec], side: float) -> list[MoverSpec]:
    """Robot-run movers walking on the path side away from the robot (``side`` = +1 left)."""
    return [dataclasses.replace(m, lateral=-side * 0.75) if m.motion == "oncoming" and m.lateral == 0.0
            else m for m in specs]
