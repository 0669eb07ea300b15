"""Scenario layouts: walls, doors, furniture, posters and lights as simple primitives.

A layout is pure data (numpy only): axis-aligned or yawed boxes, vertical cylinders, point
lights and the closed loop (a polyline in the floor plane) that the runs follow. Geometry is in
the world frame = map frame: metres, right-handed, z up, floor at z = 0.
``cloudvision_vps.world.mesh`` turns a layout into textured triangles.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

WALL_T = 0.15          # wall thickness, m
DOOR_W, DOOR_H = 1.0, 2.1


@dataclass
class Box:
    """A box of ``size`` (sx, sy, sz) centred at ``center`` (x, y, z), turned by ``yaw`` (rad)
    about z. ``surface`` picks the texture pool; ``tile`` is the size in metres of one texture
    repeat; ``fit`` maps the texture once onto each face (posters, doors)."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    surface: str
    yaw: float = 0.0
    tile: float = 1.0
    fit: bool = False
    name: str = ""
    movable: bool = False


@dataclass
class Cylinder:
    """A vertical cylinder (axis along z) from ``z0`` to ``z1`` at ``center`` (x, y)."""

    center: tuple[float, float]
    z0: float
    z1: float
    radius: float
    surface: str
    tile: float = 0.5
    segments: int = 24
    name: str = ""
    movable: bool = False


@dataclass
class Light:
    position: tuple[float, float, float]
    intensity: float = 1.0                       # radiant intensity (irradiance at 1 m)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass
class Layout:
    name: str
    boxes: list[Box]
    cylinders: list[Cylinder]
    lights: list[Light]
    loop: np.ndarray                  # (K, 2) float64 closed polyline (last != first)
    loop_smoothing: float             # m: corner rounding of the loop
    bounds: tuple[float, float, float, float]    # x0, y0, x1, y1 of the floor plan
    height: float                     # ceiling height, m
    notes: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- building blocks
def wall_x(x0: float, x1: float, y: float, h: float, surface: str, doors=(), name="wall") -> list[Box]:
    """A wall along x from x0 to x1 at y, with door openings centred at the x values in
    ``doors`` (each DOOR_W wide, DOOR_H high, a lintel above)."""
    out, start = [], x0
    for i, dx in enumerate(sorted(doors)):
        a, b = dx - DOOR_W / 2, dx + DOOR_W / 2
        if a > start + 1e-6:
            out.append(Box(((start + a) / 2, y, h / 2), (a - start, WALL_T, h), surface, name=f"{name}"))
        out.append(Box((dx, y, (DOOR_H + h) / 2), (DOOR_W, WALL_T, h - DOOR_H), surface, name=f"{name}-lintel{i}"))
        start = b
    if x1 > start + 1e-6:
        out.append(Box(((start + x1) / 2, y, h / 2), (x1 - start, WALL_T, h), surface, name=name))
    return out


def wall_y(y0: float, y1: float, x: float, h: float, surface: str, doors=(), name="wall") -> list[Box]:
    """A wall along y (see ``wall_x``)."""
    boxes = wall_x(y0, y1, x, h, surface, doors, name)
    return [dataclasses.replace(b, center=(b.center[1], b.center[0], b.center[2]),
                                size=(b.size[1], b.size[0], b.size[2])) for b in boxes]


def door_leaf(hinge: tuple[float, float], wall_dir: float, open_deg: float, name: str) -> Box:
    """An opened door leaf hinged at ``hinge`` (x, y); closed it lies along ``wall_dir`` (rad)."""
    a = wall_dir + np.deg2rad(open_deg)
    cx = hinge[0] + np.cos(a) * DOOR_W / 2
    cy = hinge[1] + np.sin(a) * DOOR_W / 2
    return Box((cx, cy, DOOR_H / 2 - 0.01), (DOOR_W - 0.04, 0.04, DOOR_H - 0.04), "door",
               yaw=float(a), fit=True, name=name)


def poster_on_wall(p: tuple[float, float], normal_deg: float, z: float, w: float, h: float,
                   name: str) -> Box:
    """A thin picture on a wall; ``p`` is the point on the wall surface, the picture faces
    ``normal_deg`` (its outward normal, deg)."""
    a = np.deg2rad(normal_deg)
    n = np.array([np.cos(a), np.sin(a)])
    c = np.asarray(p) + n * 0.012
    # the box's local +y axis is the picture normal: yaw = normal angle - 90 deg
    return Box((float(c[0]), float(c[1]), z), (w, 0.02, h), "poster", yaw=float(a - np.pi / 2),
               fit=True, name=name)


def _floor(x0, y0, x1, y1, name: str) -> Box:
    """A floor slab (top at z = 0) over [x0, x1] x [y0, y1]."""
    return Box(((x0 + x1) / 2, (y0 + y1) / 2, -0.05), (x1 - x0, y1 - y0, 0.1), "floor", tile=1.2, name=name)


def _room_shell(x0, y0, x1, y1, h) -> list[Box]:
    """Floor and ceiling slabs over [x0, x1] x [y0, y1]."""
    cx, cy, sx, sy = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0 + 2 * WALL_T, y1 - y0 + 2 * WALL_T
    return [
        Box((cx, cy, -0.05), (sx, sy, 0.1), "floor", tile=1.2, name="floor"),
        Box((cx, cy, h + 0.05), (sx, sy, 0.1), "ceiling", tile=1.5, name="ceiling"),
    ]


def _place_furniture(rng: np.random.Generator, region, n: int, keep_out, prefix: str,
                     against_walls: bool = True):
    """Random desks, cabinets, crates, bins and pillars inside ``region`` (x0, y0, x1, y1),
    not overlapping each other nor the ``keep_out`` discs ((x, y, r), ...)."""
    x0, y0, x1, y1 = region
    boxes, cyls, placed = [], [], list(keep_out)
    kinds = ["desk", "cabinet", "crate", "shelf", "bin", "pillar"]
    for i in range(n * 20):
        if len(boxes) + len(cyls) >= n:
            break
        kind = kinds[int(rng.integers(len(kinds)))]
        if kind in ("bin", "pillar"):
            r = float(rng.uniform(0.15, 0.25) if kind == "bin" else rng.uniform(0.18, 0.3))
            hgt = float(rng.uniform(0.4, 0.9)) if kind == "bin" else None
            ext = r
        else:
            sx, sy, sz = {
                "desk": (rng.uniform(1.0, 1.6), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.78)),
                "cabinet": (rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.5), rng.uniform(1.2, 2.0)),
                "crate": (rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.8), rng.uniform(0.3, 0.8)),
                "shelf": (rng.uniform(0.8, 1.4), rng.uniform(0.3, 0.4), rng.uniform(0.9, 1.8)),
            }[kind]
            ext = 0.5 * float(np.hypot(sx, sy))
        if against_walls and kind != "pillar":
            side = int(rng.integers(4))
            m = ext + 0.02
            x = rng.uniform(x0 + m, x1 - m) if side < 2 else (x0 + m if side == 2 else x1 - m)
            y = rng.uniform(y0 + m, y1 - m) if side >= 2 else (y0 + m if side == 0 else y1 - m)
        else:
            x, y = rng.uniform(x0 + ext + 0.3, x1 - ext - 0.3), rng.uniform(y0 + ext + 0.3, y1 - ext - 0.3)
        x, y = float(x), float(y)
        if x1 - x0 < 2 * ext or y1 - y0 < 2 * ext:
            continue
        if any(np.hypot(x - px, y - py) < ext + pr + 0.1 for px, py, pr in placed):
            continue
        placed.append((x, y, ext))
        name = f"{prefix}-{kind}{i}"
        if kind == "bin":
            cyls.append(Cylinder((x, y), 0.0, hgt, r, "furniture", name=name, movable=True))
        elif kind == "pillar":
            cyls.append(Cylinder((x, y), 0.0, 2.8, r, "pillar", tile=0.8, name=name))
        else:
            yaw = float(rng.uniform(-0.3, 0.3)) if kind in ("crate", "desk") else 0.0
            boxes.append(Box((x, y, sz / 2), (sx, sy, sz), "furniture", yaw=yaw, tile=0.6,
                             name=name, movable=True))
    return boxes, cyls


# --------------------------------------------------------------------------- scenarios
def small_layout(rng: np.random.Generator) -> Layout:
    """One room of 7 m x 5.5 m with furniture along the walls, a door and pictures."""
    W, D, H = 7.0, 5.5, 2.8
    t = WALL_T / 2
    boxes = _room_shell(0, 0, W, D, H)
    boxes += wall_x(-WALL_T, W + WALL_T, -t, H, "wall", name="wall-s")
    boxes += wall_x(-WALL_T, W + WALL_T, D + t, H, "wall", name="wall-n")
    boxes += wall_y(0, D, -t, H, "wall", name="wall-w")
    boxes += wall_y(0, D, W + t, H, "wall", name="wall-e")
    # a closed door on the east wall (a panel in front of the wall)
    boxes.append(Box((W - 0.03, 2.0, DOOR_H / 2), (0.04, DOOR_W, DOOR_H), "door", fit=True, name="door"))
    boxes += [
        poster_on_wall((2.0, D), -90, 1.5, 1.2, 0.9, "poster-n0"),
        poster_on_wall((5.0, D), -90, 1.4, 0.8, 1.0, "poster-n1"),
        poster_on_wall((3.5, 0.0), 90, 1.5, 1.4, 1.0, "poster-s0"),
        poster_on_wall((0.0, 2.7), 0, 1.5, 1.0, 0.8, "poster-w0"),
    ]
    keep = [(W - 0.6, 2.0, 0.7)] + [(x, y, 0.6) for x, y in _ellipse(W / 2, D / 2, 1.9, 1.2, 32)]
    fb, fc = _place_furniture(rng, (0.0, 0.0, W, D), 9, keep, "room")
    lights = [Light((2.0, 2.75, 2.6), 2.2), Light((5.0, 2.75, 2.6), 2.0, (1.0, 0.95, 0.85)),
              Light((3.5, 1.0, 1.8), 0.6, (0.9, 0.95, 1.0))]
    return Layout("small", boxes + fb, fc, lights, _ellipse(W / 2, D / 2, 1.9, 1.2, 64), 0.05,
                  (0.0, 0.0, W, D), H)


def _ellipse(cx, cy, a, b, n) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + a * np.cos(th), cy + b * np.sin(th)], -1)


def office_layout(rng: np.random.Generator) -> Layout:
    """A 28 m x 18 m floor: a corridor ring (3.05 m wide, centre loop ~77 m) around six rooms
    (two rows of three), each opening onto the corridor by a door; furniture in the rooms and
    along the corridor walls; pictures along the corridor; ceiling lights."""
    W, D, H, cw = 28.0, 18.0, 2.8, 3.2
    t = WALL_T / 2
    # one floor slab per corridor strip and per room (each its own material), one ceiling
    boxes = [b for b in _room_shell(0, 0, W, D, H) if b.surface == "ceiling"]
    ex = WALL_T
    boxes += [_floor(-ex, -ex, W + ex, cw, "floor-corr-s"), _floor(-ex, D - cw, W + ex, D + ex, "floor-corr-n"),
              _floor(-ex, cw, cw, D - cw, "floor-corr-w"), _floor(W - cw, cw, W + ex, D - cw, "floor-corr-e")]
    cyls: list[Cylinder] = []
    lights: list[Light] = []
    # exterior walls: a few segments each so they get different materials
    for k, (a, b) in enumerate([(-WALL_T, 9.0), (9.0, 19.0), (19.0, W + WALL_T)]):
        boxes += wall_x(a, b, -t, H, "wall", name=f"ext-s{k}")
        boxes += wall_x(a, b, D + t, H, "wall", name=f"ext-n{k}")
    for k, (a, b) in enumerate([(0.0, 9.0), (9.0, D)]):
        boxes += wall_y(a, b, -t, H, "wall", name=f"ext-w{k}")
        boxes += wall_y(a, b, W + t, H, "wall", name=f"ext-e{k}")
    # inner block [cw, W - cw] x [cw, D - cw] split into 2 x 3 rooms
    bx0, by0, bx1, by1 = cw, cw, W - cw, D - cw
    xs = np.linspace(bx0, bx1, 4)
    ym = (by0 + by1) / 2
    for k in range(3):
        boxes += [_floor(xs[k], by0, xs[k + 1], ym, f"floor-room-s{k}"),
                  _floor(xs[k], ym, xs[k + 1], by1, f"floor-room-n{k}")]
    for k in range(3):
        a, b = xs[k], xs[k + 1]
        door_s = float(rng.uniform(a + 1.0, b - 1.0))
        door_n = float(rng.uniform(a + 1.0, b - 1.0))
        boxes += wall_x(a, b, by0 - t, H, "wall", doors=[door_s], name=f"in-s{k}")
        boxes += wall_x(a, b, by1 + t, H, "wall", doors=[door_n], name=f"in-n{k}")
        boxes.append(door_leaf((door_s - DOOR_W / 2, by0), 0.0, float(rng.uniform(70, 110)), f"door-s{k}"))
        boxes.append(door_leaf((door_n + DOOR_W / 2, by1), np.pi, float(rng.uniform(70, 110)), f"door-n{k}"))
        for (ry0, ry1, dx, dy, tag) in ((by0, ym, door_s, by0, "s"), (ym, by1, door_n, by1, "n")):
            keep = [(dx, dy, 1.4)]
            fb, fc = _place_furniture(rng, (a + t, ry0, b - t, ry1), 6, keep, f"room-{tag}{k}")
            boxes += fb
            cyls += fc
            lights.append(Light(((a + b) / 2, (ry0 + ry1) / 2, 2.6), 2.5))
    boxes += wall_x(bx0, bx1, ym, H, "wall", name="in-mid")
    for k in (1, 2):
        boxes += wall_y(by0, ym, xs[k], H, "wall", name=f"in-x{k}s")
        boxes += wall_y(ym, by1, xs[k], H, "wall", name=f"in-x{k}n")
    boxes += wall_y(by0, by1, bx0 - t, H, "wall", name="in-w")
    boxes += wall_y(by0, by1, bx1 + t, H, "wall", name="in-e")
    # corridor: pictures, furniture against the walls, lights
    corners = np.array([[cw / 2, cw / 2], [W - cw / 2, cw / 2], [W - cw / 2, D - cw / 2], [cw / 2, D - cw / 2]])
    # distance from the corridor centre line to the wall surface: inner side (+1), outer (-1)
    half = {1: cw / 2 - WALL_T, -1: cw / 2}
    for i in range(4):
        p, q = corners[i], corners[(i + 1) % 4]
        d = (q - p) / np.linalg.norm(q - p)
        n_in = np.array([-d[1], d[0]])            # towards the inner block (loop is ccw)
        L = float(np.linalg.norm(q - p))
        for s in np.arange(2.5, L - 1.0, 4.0):
            side = 1 if int(s / 4.0) % 2 == 0 else -1
            c = p + d * (s + rng.uniform(-0.6, 0.6))
            wall_pt = c + side * n_in * half[side]
            ang = float(np.rad2deg(np.arctan2(-side * n_in[1], -side * n_in[0])))
            boxes.append(poster_on_wall(tuple(wall_pt), ang, float(rng.uniform(1.3, 1.6)),
                                        float(rng.uniform(0.7, 1.4)), float(rng.uniform(0.6, 1.0)),
                                        f"poster-c{i}-{int(s)}"))
        for s in np.arange(4.5, L - 2.0, 5.5):
            side = -1 if int(s / 5.5) % 2 == 0 else 1
            c = p + d * (s + rng.uniform(-1.0, 1.0))
            depth = float(rng.uniform(0.3, 0.42))
            pos = c + side * n_in * (half[side] - depth / 2 - 0.02)
            if rng.random() < 0.35:
                cyls.append(Cylinder((float(pos[0]), float(pos[1])), 0.0, float(rng.uniform(0.5, 1.1)),
                                     depth / 2, "furniture", name=f"corr-bin{i}-{int(s)}", movable=True))
            else:
                along = float(rng.uniform(0.6, 1.4))
                size = (along, depth, float(rng.uniform(0.5, 1.9)))
                boxes.append(Box((float(pos[0]), float(pos[1]), size[2] / 2), size, "furniture",
                                 yaw=float(np.arctan2(d[1], d[0])), tile=0.6,
                                 name=f"corr-box{i}-{int(s)}", movable=True))
        for s in np.arange(2.0, L, 5.0):
            c = p + d * s
            lights.append(Light((float(c[0]), float(c[1]), 2.6), 1.6, (1.0, 0.97, 0.9)))
    # the runs start in the middle of the south corridor, heading east (counter-clockwise)
    loop = np.vstack([[(W / 2, cw / 2)], corners[1:], corners[:1]])
    return Layout("office", boxes, cyls, lights, loop, 1.0, (0.0, 0.0, W, D), H,
                  notes={"corridor_width_m": cw})


def changed_layout(layout: Layout, rng: np.random.Generator, n_moved: int = 5) -> tuple[Layout, list[str]]:
    """The same site with ``n_moved`` movable objects moved: boxes slid 0.3-0.8 m along their
    own x axis and turned by up to 9 deg, cylinders shifted 0.3-0.5 m.
    Returns the new layout and the names of the moved objects."""
    boxes = [dataclasses.replace(b) for b in layout.boxes]
    cyls = [dataclasses.replace(c) for c in layout.cylinders]
    movable = [("b", i) for i, b in enumerate(boxes) if b.movable] + \
              [("c", i) for i, c in enumerate(cyls) if c.movable]
    pick = rng.choice(len(movable), size=min(n_moved, len(movable)), replace=False)
    moved = []
    for j in sorted(int(k) for k in pick):
        kind, i = movable[j]
        if kind == "b":      # slid along its own x axis (along the wall) and turned a little
            b = boxes[i]
            dist = float(rng.uniform(0.3, 0.8) * rng.choice([-1.0, 1.0]))
            dx, dy = dist * np.cos(b.yaw), dist * np.sin(b.yaw)
            boxes[i] = dataclasses.replace(b, center=(b.center[0] + dx, b.center[1] + dy, b.center[2]),
                                           yaw=b.yaw + float(rng.uniform(-0.15, 0.15)))
            moved.append(b.name)
        else:
            c = cyls[i]
            ang, dist = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 0.5)
            cyls[i] = dataclasses.replace(c, center=(c.center[0] + float(np.cos(ang) * dist),
                                                     c.center[1] + float(np.sin(ang) * dist)))
            moved.append(c.name)
    return dataclasses.replace(layout, boxes=boxes, cylinders=cyls), moved
