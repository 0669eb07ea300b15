"""A small tf buffer: static and time-stamped transforms between named frames.

``lookup(target, source, t)`` returns ``T_target_source`` (maps source-frame points into the
target frame) by chaining edges through the frame graph; dynamic edges are interpolated on
SE(3) at ``t`` (``t = None`` uses static edges only).

Each dynamic edge keeps its samples in arrays sorted once (again only after new samples
arrive), so a lookup is a binary search plus one interpolation: O(log n) in the number of
samples. The frame chain between two frames is cached until the graph changes.
"""
from __future__ import annotations

from collections import defaultdict, deque

import numpy as np

from cloudvision_vps.geometry import Pose, quat_xyzw_to_rotmat

#: A dynamic edge answers outside its sample range only this close (s) to an end sample.
EDGE_SLACK = 1e-3


def pose_from_ros(translation, rotation) -> Pose:
    """geometry_msgs Vector3/Point + Quaternion -> Pose."""
    return Pose.from_quat_xyzw(
        np.array([rotation.x, rotation.y, rotation.z, rotation.w]),
        np.array([translation.x, translation.y, translation.z]),
    )


class _Track:
    """The samples of one dynamic edge: appended in any order, sorted on first use."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._q: list[tuple[float, float, float, float]] = []
        self._p: list[tuple[float, float, float]] = []
        self._sorted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t: float, q_xyzw, p) -> None:
        self._t.append(t)
        self._q.append(q_xyzw)
        self._p.append(p)
        self._sorted = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times (N,), quaternions (N, 4), translations (N, 3)) sorted by time, with
        repeated stamps kept once (the first received)."""
        if self._sorted is None:
            t = np.asarray(self._t, np.float64)
            order = np.argsort(t, kind="stable")
            t = t[order]
            keep = np.concatenate([[True], np.diff(t) > 0]) if len(t) else np.zeros(0, bool)
            self._sorted = (t[keep], np.asarray(self._q, np.float64)[order][keep],
                            np.asarray(self._p, np.float64)[order][keep])
        return self._sorted

    def pose(self, k: int) -> Pose:
        _, q, p = self.arrays()
        return Pose(quat_xyzw_to_rotmat(q[k]), p[k])

    def at(self, t: float) -> Pose | None:
        """The pose at ``t``, interpolated between the two samples around it; outside the
        samples only within EDGE_SLACK of an end sample (no extrapolation)."""
        times, _, _ = self.arrays()
        n = len(times)
        if n == 0:
            return None
        if n == 1 or t < times[0] or t > times[-1]:
            k = 0 if abs(t - times[0]) <= abs(t - times[-1]) else n - 1
            return self.pose(k) if abs(times[k] - t) <= EDGE_SLACK else None
        i = min(int(np.searchsorted(times, t, side="right")) - 1, n - 2)
        a = (t - times[i]) / (times[i + 1] - times[i])
        return self.pose(i).interpolate(self.pose(i + 1), float(a))

    def span(self) -> tuple[float, float] | None:
        times, _, _ = self.arrays()
        return (float(times[0]), float(times[-1])) if len(times) else None


class TfBuffer:
    def __init__(self) -> None:
        self.static: dict[tuple[str, str], Pose] = {}
        self.dynamic: dict[tuple[str, str], _Track] = defaultdict(_Track)
        self._chains: dict[tuple[str, str], list[str] | None] = {}

    def add(self, transforms, static: bool) -> None:
        """geometry_msgs/TransformStamped list: header.frame_id = parent, child_frame_id."""
        for tr in transforms:
            key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            r, p = tr.transform.rotation, tr.transform.translation
            if static:
                self.static[key] = pose_from_ros(p, r)
                self._chains.clear()
            else:
                if key not in self.dynamic:
                    self._chains.clear()
                s = tr.header.stamp
                self.dynamic[key].add(float(s.sec) + 1e-9 * float(s.nanosec),
                                      (float(r.x), float(r.y), float(r.z), float(r.w)),
                                      (float(p.x), float(p.y), float(p.z)))

    def num_samples(self) -> int:
        return sum(len(tr) for tr in self.dynamic.values())

    def _edge(self, parent: str, child: str, t: float | None) -> Pose | None:
        if (parent, child) in self.static:
            return self.static[(parent, child)]
        track = self.dynamic.get((parent, child))
        if track is None or t is None:
            return None
        return track.at(t)

    def _chain(self, target: str, source: str) -> list[str] | None:
        key = (target, source)
        if key in self._chains:
            return self._chains[key]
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
            for g in sorted(graph[f]):
                if g not in prev:
                    prev[g] = f
                    queue.append(g)
        chain = None
        if source in prev:
            chain = [source]
            while prev[chain[-1]] is not None:
                chain.append(prev[chain[-1]])
            chain.reverse()  # target, ..., source
        self._chains[key] = chain
        return chain

    def lookup(self, target: str, source: str, t: float | None) -> Pose | None:
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return Pose.identity()
        chain = self._chain(target, source)
        if chain is None:
            return None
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


class Trajectory:
    """A sampled trajectory (e.g. odometry): ``at(t)`` interpolates on SE(3) in O(log n), or
    gives None more than EDGE_SLACK s outside the samples."""

    def __init__(self) -> None:
        self._track = _Track()
        self.frames: tuple[str, str] | None = None  # (parent, child) when read from messages

    def __len__(self) -> int:
        return len(self._track)

    @classmethod
    def from_poses(cls, times, poses) -> "Trajectory":
        tr = cls()
        for t, P in zip(times, poses):
            tr.add_pose(float(t), P)
        return tr

    def add_pose(self, t: float, P: Pose) -> None:
        self._track.add(t, tuple(P.quat_xyzw()), tuple(P.t))

    def add_ros(self, t: float, position, orientation) -> None:
        """A geometry_msgs Point + Quaternion sample."""
        o, p = orientation, position
        self._track.add(t, (float(o.x), float(o.y), float(o.z), float(o.w)),
                        (float(p.x), float(p.y), float(p.z)))

    def at(self, t: float) -> Pose | None:
        return self._track.at(t)

    def then(self, T: Pose):
        """t -> at(t) @ T (None where at(t) is None)."""
        def at(t: float) -> Pose | None:
            P = self._track.at(t)
            return None if P is None else P @ T

        return at
