"""A tiny procedural scene for the map-building tests: a room with a box and a pillar,
ray-cast with open3d, written out in the recording layouts the readers take."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, so3_exp

CAM = Camera.pinhole(160, 120, 120.0, 120.0, 79.5, 59.5)
# LiDAR frame: x forward, y left, z up; camera optical: x right, y down, z forward.
R_CAM_LIDAR = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float)
T_CAM_LIDAR = Pose(R_CAM_LIDAR, [0.05, -0.10, 0.02])


class Room:
    """Walls of a 12 x 8 x 3 m room, a 1.5 m box, a pillar and ten smaller boxes along the
    long walls (some floating: shelves), clear of the trajectory."""

    def __init__(self) -> None:
        import open3d as o3d

        meshes = []
        room = o3d.geometry.TriangleMesh.create_box(12, 8, 3)
        room.translate((-6, -4, 0))
        meshes.append(room)
        box = o3d.geometry.TriangleMesh.create_box(1.5, 1.5, 1.5)
        box.translate((1.0, 1.5, 0))
        meshes.append(box)
        pillar = o3d.geometry.TriangleMesh.create_box(0.4, 0.4, 3)
        pillar.translate((-2.0, -2.5, 0))
        meshes.append(pillar)
        rng = np.random.default_rng(3)  # furniture: structure for LiDAR odometry
        for _ in range(10):
            sx, sy, sz = rng.uniform(0.3, 1.0, 3)
            b = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
            b.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, 0, rng.uniform(0, 1.5))), (0, 0, 0))
            x, y = rng.uniform(-5.5, 5.0), rng.choice([rng.uniform(-3.8, -2.2), rng.uniform(2.2, 3.5)])
            b.translate((x, y, rng.uniform(0, 1.5)))
            meshes.append(b)
        mesh = meshes[0]
        for m in meshes[1:]:
            mesh += m
        self.mesh = mesh
        self.rc = o3d.t.geometry.RaycastingScene()
        self.rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """-> (N,) hit distance along unit dirs (inf: none)."""
        import open3d as o3d

        o = np.broadcast_to(np.asarray(origin, np.float32), dirs.shape)
        rays = np.concatenate([o, dirs.astype(np.float32)], 1)
        return self.rc.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)))["t_hit"].numpy()

    def distance(self, points: np.ndarray) -> np.ndarray:
        import open3d as o3d

        return self.rc.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy()

    def depth(self, camera: Camera, T_world_cam: Pose) -> np.ndarray:
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        rays = camera.unproject(np.stack([u.ravel(), v.ravel()], -1).astype(float))
        n = np.linalg.norm(rays, axis=1, keepdims=True)
        t = self.cast(T_world_cam.t, (rays / n) @ T_world_cam.R.T)
        z = np.where(np.isfinite(t), t / n[:, 0], 0.0)
        return z.reshape(camera.height, camera.width).astype(np.float32)

    def scan(self, T_world_lidar: Pose, beams: int = 32, azimuths: int = 360,
             seed: int | None = None) -> np.ndarray:
        """A spinning-LiDAR scan -> (N, 3) float32 in the LiDAR frame. With ``seed``, the
        firing azimuths are jittered per scan (like a real sensor, which does not fire at the
        same angles every turn: exact repeats make point-to-point ICP stick)."""
        rng = np.random.default_rng(seed)
        el = np.radians(np.linspace(-25, 25, beams))
        jitter = rng.uniform(0, 1, (azimuths, 1)) if seed is not None else 0.0
        az = np.radians((np.arange(azimuths)[:, None] + jitter) * 360.0 / azimuths).ravel()
        E, A = np.meshgrid(el, az)
        d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
        t = self.cast(T_world_lidar.t, d @ T_world_lidar.R.T)
        ok = np.isfinite(t)
        return (d[ok] * t[ok, None]).astype(np.float32)


def trajectory(n: int, step: float = 0.5) -> list[Pose]:
    """Camera poses (T_world_cam) moving ``step`` m per frame along x at 1.4 m height and
    turning 0.16 rad per metre."""
    out = []
    for i in range(n):
        yaw = 0.16 * step * i
        R_world_lidar = so3_exp(np.array([0, 0, yaw]))
        T_world_lidar = Pose(R_world_lidar, [-3.0 + step * i, -0.5 + 0.2 * step * i, 1.4])
        out.append(T_world_lidar @ T_CAM_LIDAR.inverse())
    return out


def texture_png(seed: int, camera: Camera = CAM) -> bytes:
    import cv2

    img = np.random.default_rng(seed).integers(0, 255, (camera.height, camera.width, 3), np.uint8)
    return cv2.imencode(".png", img)[1].tobytes()


def write_kitti(root: Path, room: Room, n: int = 6, baseline: float = 0.0,
                step: float = 0.5) -> list[Pose]:
    """KITTI layout. Poses are of camera 0; image_2 sits ``baseline`` m to the right of it
    (P2 = K [I | -K b e_x]), like KITTI's colour camera. -> true T_world_cam2."""
    for d in ("velodyne", "image_2"):
        (root / d).mkdir(parents=True, exist_ok=True)
    T_wc2 = trajectory(n, step)
    T_cam2_cam0 = Pose(np.eye(3), [-baseline, 0, 0])
    T_cam0_lidar = T_cam2_cam0.inverse() @ T_CAM_LIDAR
    K = CAM.K
    P0 = np.hstack([K, np.zeros((3, 1))])
    P2 = np.hstack([K, K @ T_cam2_cam0.t[:, None]])
    with open(root / "calib.txt", "w") as f:
        for k, P in enumerate([P0, P0, P2, P2]):
            f.write(f"P{k}: " + " ".join(f"{x:.12e}" for x in P.ravel()) + "\n")
        f.write("Tr: " + " ".join(f"{x:.12e}" for x in T_cam0_lidar.matrix()[:3].ravel()) + "\n")
    lines = []
    for i, T in enumerate(T_wc2):
        T_w_c0 = T @ T_cam2_cam0
        lines.append(" ".join(f"{x:.12e}" for x in T_w_c0.matrix()[:3].ravel()))
        pts = room.scan(T @ T_CAM_LIDAR, seed=i)
        np.hstack([pts, np.ones((len(pts), 1), np.float32)]).astype(np.float32).tofile(
            root / "velodyne" / f"{i:06d}.bin")
        (root / "image_2" / f"{i:06d}.png").write_bytes(texture_png(i))
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    (root / "times.txt").write_text("\n".join(f"{0.1 * i:.6f}" for i in range(n)) + "\n")
    return T_wc2


def write_7scenes(root: Path, room: Room, n: int = 4, depth_cam: Camera | None = None) -> list[Pose]:
    import cv2

    root.mkdir(parents=True, exist_ok=True)
    depth_cam = depth_cam or Camera.pinhole(160, 120, 146.25, 146.25, 80, 60)
    T = trajectory(n)
    for i, T_wc in enumerate(T):
        stem = root / f"frame-{i:06d}"
        d = room.depth(depth_cam, T_wc)
        cv2.imwrite(f"{stem}.depth.png", np.round(d * 1000).astype(np.uint16))
        Path(f"{stem}.color.png").write_bytes(texture_png(i))
        np.savetxt(f"{stem}.pose.txt", T_wc.matrix())
    return T


def write_tum(root: Path, room: Room, n: int = 4) -> list[Pose]:
    import cv2

    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    T = trajectory(n)
    cam = Camera.pinhole(160, 120, 131.25, 131.25, 79.875, 59.875)
    rgb, dep, gt = [], [], []
    for i, T_wc in enumerate(T):
        t = 100.0 + 0.1 * i
        (root / "rgb" / f"{t:.6f}.png").write_bytes(texture_png(i))
        d = room.depth(cam, T_wc)
        cv2.imwrite(str(root / "depth" / f"{t + 0.004:.6f}.png"), np.round(d * 5000).astype(np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
        q = T_wc.quat_xyzw()
        gt.append(f"{t - 0.01:.6f} " + " ".join(f"{x:.9f}" for x in [*T_wc.t, *q]))
    gt.append(f"{100.0 + 0.1 * n:.6f} " + " ".join(f"{x:.9f}" for x in [*T[-1].t, *T[-1].quat_xyzw()]))
    (root / "rgb.txt").write_text("# color images\n" + "\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("# depth maps\n" + "\n".join(dep) + "\n")
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt) + "\n")
    return T


def write_folder(root: Path, room: Room, n: int = 4) -> list[Pose]:
    import open3d as o3d

    (root / "images").mkdir(parents=True, exist_ok=True)
    T = trajectory(n)
    pcd = room.mesh.sample_points_uniformly(20000)
    o3d.io.write_point_cloud(str(root / "cloud.ply"), pcd)
    lines = []
    for i, T_wc in enumerate(T):
        t = 5.0 + i
        (root / "images" / f"{t:.3f}.png").write_bytes(texture_png(i))
        lines.append(f"{t:.3f} " + " ".join(f"{x:.9f}" for x in [*T_wc.t, *T_wc.quat_xyzw()]))
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    (root / "camera.json").write_text(json.dumps(CAM.to_dict()))
    return T
