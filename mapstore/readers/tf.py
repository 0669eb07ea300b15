"""A small tf buffer: static and time-stamped transforms between named frames.

``lookup(target, source, t)`` returns ``T_target_source`` (maps source-frame points into the
target frame) by chaining edges through the frame graph; dynamic edges are interpolated on
SE(3) at ``t`` (``t = None`` uses static edges only).
"""
from __future__ import annotations

from collections import defaultdict, deque

import numpy as np

from cloudvision_vps.geometry import Pose, interpolate_poses


def pose_from_ros(translation, rotation) -> Pose:
    """geometry_msgs Vector3/Point + Quaternion -> Pose."""
    return Pose.from_quat_xyzw(
        np.array([rotation.x, rotation.y, rotation.z, rotation.w]),
        np.array([translation.x, translation.y, translation.z]),
    )


class TfBuffer:
    def __init__(self) -> None:
        self.static: dict[tuple[str, str], Pose] = {}
        self.dynamic: dict[tuple[str, str], list[tuple[float, Pose]]] = defaultdict(list)

    def add(self, transforms, static: bool) -> None:
        """geometry_msgs/TransformStamped list: header.frame_id = parent, child_frame_id."""
        for tr in transforms:
            key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            T = pose_from_ros(tr.transform.translation, tr.transform.rotation)
            if static:
                self.static[key] = T
            else:
                s = tr.header.stamp
                self.dynamic[key].append((float(s.sec) + 1e-9 * float(s.nanosec), T))

    def _edge(self, parent: str, child: str, t: float | None) -> Pose | None:
        if (parent, child) in self.static:
            return self.static[(parent, child)]
        samples = self.dynamic.get((parent, child))
        if not samples or t is None:
            return None
        samples = sorted(samples, key=lambda s: s[0])
        times = np.array([s[0] for s in samples])
        if len(times) == 1 or t < times[0] or t > times[-1]:
            k = int(np.argmin(np.abs(times - t)))
            return samples[k][1] if abs(times[k] - t) < 1e-3 else None
        keep = np.concatenate([[True], np.diff(times) > 0])
        return interpolate_poses(times[keep], [s[1] for s, k in zip(samples, keep) if k], [t])[0]

    def lookup(self, target: str, source: str, t: float | None) -> Pose | None:
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return Pose.identity()
        graph = defaultdict(set)
        for p, c in list(self.static) + list(self.dynamic):
            graph[p].add(c)
            graph[c].add(p)
        # breadth-first search for the chain target -> ... -> source
        prev = {target: None}
        queue = deque([target])
        while queue:
            f = queue.popleft()
            if f == source:
                break
            for g in graph[f]:
                if g not in prev:
                    prev[g] = f
                    queue.append(g)
        if source not in prev:
            return None
        chain = [source]
        while prev[chain[-1]] is not None:
            chain.append(prev[chain[-1]])
        chain.reverse()  # target, ..., source
        T = Pose.identity()
        for a, b in zip(chain[:-1], chain[1:]):
            E = self._edge(a, b, t)
            if E is None:
                inv = self._edge(b, a, t)
                if inv is None:
                    return None
                E = inv.inverse()
            T = T @ E
        return T
