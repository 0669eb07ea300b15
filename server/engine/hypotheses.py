"""Where the alignment starts: typed starting poses and the sources that make them.

A ``Start`` is an initial ``T_cam_map`` with what made it (kind, reference image, PnP
inliers and votes). The sources, tried by ``pipeline.Localizer`` in the order of
``sources()`` while each is ``wanted`` by the search's one stop rule (``settled``: some
alignment reached ``pipeline.SETTLE_SUPPORT``), are:

1. ``PriorStart``: the caller's prior pose;
2. ``RetrievedPnP``: PnP against each retrieved reference, one at a time (matches cached per
   database image in ``init.QueryMatches``; a pose agreeing with an earlier one is a
   confirmation, not a new start); once the search is settled, the rest of the references
   still run PnP, and a start at another place with as many inliers (a *rival*: the settled
   pose may be its alias) is aligned too, so the verdict compares the two;
3. ``PooledPnP``: one PnP on the pooled matches of up to ``pnp_pool_size`` map images around
   each of ``pnp_pool_seeds`` distinct retrieved places (a wide baseline has a handful of
   inliers against each image, enough against all of them);
4. ``SpreadPnP``: PnP against map images spread around the distinct retrieved places
   (aliasing, below);
5. ``DeepPnP``: pooled PnP at places further down the retrieval's ranking;
6. ``RetrievedPoses``: when nothing else made a start (no prior, no keypoints), the
   references' own poses, each also panned about its y axis.

Repetitive scenes (a corridor whose doors, lights and panels repeat every metre) alias: a
database image one period away from the query looks like the query, and PnP against it
returns a pose one period off, with as many inliers as the truth. Retrieval cannot tell
these images apart, so the retrieved references are widened with map images spread around
the best of them (at least ``step_m`` apart, up to ``radius_m`` away): some of them see the
query's place from near its pose and give the right PnP pose. The PnP poses are then
clustered (poses that agree are one start, the one with most inliers speaks for it)
and ranked by inliers; the dense alignment and its support decide among the few best.
"""
from __future__ import annotations

from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterator

import numpy as np

from cloudvision_vps.geometry import Camera, Pose

from . import retrieve

if TYPE_CHECKING:
    from .init import QueryMatches
    from .prepared import PreparedMap
    from .results import Prior


# What no user would choose (constants with the reason):
PNP_AGREE_M, PNP_AGREE_DEG = 0.1, 2.0  # PnP poses this close are one start (most inliers speaks)
MIN_HYPOTHESES = 2           # a settled search still aligns this many PnP starts (of the per-
#                              reference PnP, or of one batch) unless a second reference confirmed
SPREAD_SEEDS = 2             # spread PnP: map images around this many distinct retrieved places,
SPREAD_RADIUS_M = 3.0        # ... within this of them,
SPREAD_STEP_M = 0.4          # ... at least this far from each other, their axes within
SPREAD_ANGLE_DEG = 60.0      # ... this of a place's; also when settled, while
SPREAD_BELOW_SUPPORT = 0.9   # ... the best support is below this and
SPREAD_CHECK = 5             # ... these best references lie at more than one place
POOL_RADIUS_M = 1.5          # pooled PnP: a place's images within this of it (places this far apart),
POOL_ANGLE_DEG = 45.0        # ... within this angle of its axis,
POOL_STEP_M = 0.2            # ... at least this far from each other
DEEP_RANKS_PER_PLACE = 5     # deep PnP: one place per this many ranks down to deep_references
#                              (60 -> 12 places by default, 100 -> 20 in the wide_baseline preset)
PAN_DEG = 7.5                # reference poses (the fallback): panned by up to +- this ...
PAN_STEP_DEG = 7.5           # ... in these steps,
REFERENCE_TRIES = 3          # ... pre-scored on the coarsest level, this many aligned
RIVAL_M, RIVAL_DEG = 0.25, 5.0  # settled: a PnP start this far from the best pose (RetrievedPnP) ...
RIVAL_FRACTION = 0.5         # ... with this share of its start's PnP inliers is a rival, aligned too,
RIVAL_TRIES = 3              # ... at most this many (office-moving: 4 -> 0 aliased poses; README "Aliases")


@dataclass(frozen=True)
class Start:
    """A starting ``T_cam_map`` and what made it. ``kind``: "prior", "pnp" (a PnP pose: the
    alignment runs on the finest levels, with keypoint anchors) or "reference" (a database
    image's pose: a rough start, aligned over every level)."""

    kind: str
    T_cam_map: Pose
    reference: str = ""    # database image of the PnP (the first of a pool) or of the pose
    inliers: int = 0       # PnP inliers
    votes: int = 0         # PnP poses (groups of map images) that agreed with this one
    images: int = 1        # map images whose keypoint matches were pooled in its PnP
    pan_deg: float = 0.0   # "reference": turned by this about the camera's y axis

    @property
    def all_levels(self) -> bool:
        """Align over every level (a rough start) rather than only the finest ones (a PnP
        start is already inside their basin)."""
        return self.kind != "pnp"

    @property
    def source(self) -> str:
        """For messages and ``details["hypotheses"]``: "prior", "pnp:<ref>:<inliers>:<votes>",
        "pool<images>:<ref>:<inliers>:<votes>", "reference:<ref>:<pan>"."""
        if self.kind == "pnp":
            kind = "pnp" if self.images == 1 else f"pool{self.images}"
            return f"{kind}:{self.reference}:{self.inliers}:{self.votes}"
        if self.kind == "reference":
            return f"reference:{self.reference}:{self.pan_deg:+.0f}"
        return self.kind


@dataclass(frozen=True)
class PnPCandidate:
    reference: int       # database image id the PnP ran against
    T_cam_map: Pose
    num_inliers: int
    votes: int = 1       # references whose PnP agreed with this pose


def spread_references(T_map_cam_db: "retrieve.CameraCentres | list[Pose]", retrieved: list[int],
                      seeds: int, radius_m: float,
                      max_angle_deg: float, step_m: float, limit: int) -> list[int]:
    """Map images near up to ``seeds`` retrieved ones at distinct places (each seed more than
    ``radius_m`` from the earlier seeds: where the retrieval is split between look-alike
    places, every place gets neighbours), centre within ``radius_m`` and axis within
    ``max_angle_deg`` of a seed, greedily chosen at least ``step_m`` from each other and from
    every retrieved image, nearest first; at most ``limit`` ids, none of ``retrieved``."""
    db = retrieve.as_camera_centres(T_map_cam_db)
    if not len(db) or limit <= 0 or not retrieved:
        return []
    centres = db.centres
    seed_ids = distinct_places(db, retrieved, radius_m, seeds)
    per_seed = -(-limit // len(seed_ids))
    chosen = [centres[i] for i in retrieved]
    taken = set(int(i) for i in retrieved)
    out: list[int] = []
    for s in seed_ids:
        near = retrieve.references_near(db, centres[s], db.axes[s], len(db), radius_m,
                                        max_angle_deg)
        added = 0
        for j in (int(x) for x in near):
            if j in taken:
                continue
            if np.min(np.linalg.norm(np.stack(chosen) - centres[j], axis=1)) < step_m:
                continue
            taken.add(j)
            chosen.append(centres[j])
            out.append(j)
            added += 1
            if added >= per_seed or len(out) >= limit:
                break
    return out


def poses_agree(T_a: Pose, T_b: Pose, max_m: float, max_deg: float) -> bool:
    """Do two poses (both ``T_map_cam``, or both ``T_cam_map`` inverted by the caller) agree:
    camera centres within ``max_m`` and rotations within ``max_deg``? The one test of "same
    pose" of the engine (PnP clusters, known hypotheses, the verdict's agreement)."""
    dt, dr = T_a.distance(T_b)
    return dt <= max_m and dr <= max_deg


def cluster_poses(cands: list[PnPCandidate], agree_m: float, agree_deg: float) -> list[PnPCandidate]:
    """Merge candidates whose poses agree within (``agree_m``, ``agree_deg``): the one with
    most inliers represents its cluster, ``votes`` counts the members. Ranked by votes, then
    inliers, best first."""
    reps: list[PnPCandidate] = []
    for c in sorted(cands, key=lambda c: -c.num_inliers):
        T = c.T_cam_map.inverse()
        for k, r in enumerate(reps):
            if poses_agree(r.T_cam_map.inverse(), T, agree_m, agree_deg):
                reps[k] = PnPCandidate(r.reference, r.T_cam_map, r.num_inliers, r.votes + 1)
                break
        else:
            reps.append(c)
    return sorted(reps, key=lambda r: (-r.num_inliers, -r.votes))


def distinct_places(T_map_cam_db: "retrieve.CameraCentres | list[Pose]", ids: list[int],
                    min_apart_m: float, limit: int) -> list[int]:
    """Of ``ids`` (rank order), those more than ``min_apart_m`` from every earlier one kept,
    at most ``limit``: one seed per retrieved place."""
    db = retrieve.as_camera_centres(T_map_cam_db)
    seeds: list[int] = []
    for i in ids:
        if len(seeds) >= limit:
            break
        if all(np.linalg.norm(db.centres[i] - db.centres[j]) > min_apart_m for j in seeds):
            seeds.append(int(i))
    return seeds


def place_group(T_map_cam_db: "retrieve.CameraCentres | list[Pose]", centre: np.ndarray,
                axis: np.ndarray, radius_m: float, max_angle_deg: float, step_m: float,
                size: int) -> list[int]:
    """Up to ``size`` map images around a camera centre (3,) / optical axis (3,): within
    ``radius_m`` and ``max_angle_deg``, nearest first, each at least ``step_m`` from the
    others. Their keypoint matches are pooled into one PnP: a view 25 deg and 0.5 m off every
    database image has a handful of inliers against each, enough against all together."""
    db = retrieve.as_camera_centres(T_map_cam_db)
    out: list[int] = []
    for j in retrieve.references_near(db, centre, axis, len(db), radius_m, max_angle_deg):
        if all(np.linalg.norm(db.centres[j] - db.centres[o]) >= step_m for o in out):
            out.append(int(j))
            if len(out) >= size:
                break
    return out


# ---------------------------------------------------------------------- the sources of starts
def pan_angles(max_deg: float, step_deg: float) -> list[float]:
    """0, then +-step, +-2 step, ... up to +-max_deg (degrees)."""
    k = int(max_deg // step_deg) if max_deg > 0 and step_deg > 0 else 0
    return [0.0] + [sgn * j * step_deg for j in range(1, k + 1) for sgn in (1, -1)]


def panned(T_map_cam: Pose, yaw_deg: float) -> Pose:
    """``T_cam_map`` of a camera at ``T_map_cam`` turned by ``yaw_deg`` about its own y axis
    (image down: a pan for an upright camera)."""
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return (T_map_cam @ Pose(R, np.zeros(3))).inverse()


Timer = Callable[[str], AbstractContextManager]
# ``st`` below: the query's ``factory.Stages`` (not imported: factory -> verify -> here)


class PnPStarts:
    """PnP of one query against groups of map images (a group of one: that image's matches;
    more: their matches pooled), agreeing poses merged; a pose agreeing with a start made
    earlier is a *confirmation* (counted), not a new start."""

    def __init__(self, prepared: "PreparedMap", qm: "QueryMatches", camera: Camera,
                 agree_m: float, agree_deg: float):
        self.prepared, self.qm, self.camera = prepared, qm, camera
        self.agree_m, self.agree_deg = agree_m, agree_deg
        self.made: list[Start] = []
        self.confirmations = 0

    def __call__(self, groups: list[list[int]]) -> list[Start]:
        """New starts, most inliers first."""
        cands, size = [], {}
        for g in groups:
            pnp = self.qm.pnp(g, self.camera) if g else None
            if pnp is not None:
                cands.append(PnPCandidate(g[0], pnp.T_cam_map, pnp.num_inliers))
                size[g[0]] = len(g)
        out = []
        for c in cluster_poses(cands, self.agree_m, self.agree_deg):
            T = c.T_cam_map.inverse()
            if any(poses_agree(s.T_cam_map.inverse(), T, self.agree_m, self.agree_deg)
                   for s in self.made):
                self.confirmations += c.votes
                continue
            out.append(Start("pnp", c.T_cam_map, self.prepared.names[c.reference],
                             c.num_inliers, c.votes, size[c.reference]))
        self.made += out
        return out


class Source:
    """Starting poses in batches, made lazily: the search asks ``wanted(search)`` before it
    takes each batch of ``batches()``, and aligns what ``admit(batch, search)`` keeps of it
    (``search``: ``settled``, ``best``, ``tried``, ``attempts``)."""

    def wanted(self, search) -> bool:
        return not search.settled

    def admit(self, batch: list[Start], search) -> list[Start]:
        return batch

    def batches(self) -> Iterator[list[Start]]:
        raise NotImplementedError


class PriorStart(Source):
    """The caller's prior pose (a rough start)."""

    def __init__(self, prior: "Prior | None"):
        self.prior = prior

    def batches(self):
        if self.prior is not None:
            yield [Start("prior", self.prior.T_map_cam.inverse())]


class RetrievedPnP(Source):
    """PnP against each retrieved reference in rank order. Runs when the search is not
    settled; once it is, goes on until a second reference confirmed a pose or
    ``MIN_HYPOTHESES`` PnP starts exist, and then through the rest of the references for
    *rivals* (``admit``): look-alike places the settled pose may have been confused with."""

    def __init__(self, pnp: PnPStarts, refs: list[int], st: Any, timer: Timer):
        self.pnp, self.refs, self.st, self.timer = pnp, refs, st, timer
        self.ran = False
        self.rivals = 0
        self._before = (0, 0)  # (starts made, confirmations) before the latest batch's PnP

    def _confirmed(self, search, made: int, confirmations: int) -> bool:
        return search.settled and (confirmations > 0 or made >= MIN_HYPOTHESES)

    def wanted(self, search) -> bool:
        if not self.ran:
            return not search.settled
        return (not self._confirmed(search, len(self.pnp.made), self.pnp.confirmations)
                or self.rivals < RIVAL_TRIES)

    def admit(self, batch: list[Start], search) -> list[Start]:
        """Every new start while the search was not confirmed when its PnP ran; after that
        only the rivals: starts at another place than the best pose (beyond ``RIVAL_M`` /
        ``RIVAL_DEG``) with ``RIVAL_FRACTION`` of that pose's PnP inliers, at most
        ``RIVAL_TRIES`` in all. A repeated corridor or a copy of a room gives PnP poses one
        period off with as many inliers as the truth (office-moving: 4 of 287 localized poses
        were such an alias, the right pose a start or two further down the references, better
        supported; server/engine/README.md, "Aliases")."""
        if not self._confirmed(search, *self._before):
            return batch
        best = max(search.attempts, key=lambda a: a.score)
        T_best = best.result.T_cam_map.inverse()
        need = RIVAL_FRACTION * max(best.start.inliers, 1)
        out = [s for s in batch if s.inliers >= need
               and not poses_agree(s.T_cam_map.inverse(), T_best, RIVAL_M, RIVAL_DEG)]
        out = out[: max(RIVAL_TRIES - self.rivals, 0)]
        self.rivals += len(out)
        return out

    def batches(self):
        if not self.refs:
            return
        self.ran = True
        for i in self.refs:
            self._before = (len(self.pnp.made), self.pnp.confirmations)
            with self.timer("init"):
                new = self.pnp([[i]])
            yield new


class _AfterRetrievedPnP(Source):
    """A PnP source that runs only after ``RetrievedPnP`` did (a prior that settled the
    search skips every PnP)."""

    def __init__(self, first: RetrievedPnP):
        self.first, self.pnp, self.st, self.timer = first, first.pnp, first.st, first.timer
        self.db = first.pnp.prepared.camera_centres

    def wanted(self, search) -> bool:
        return self.first.ran and not search.settled

    def groups(self, ids: list[int], limit: int) -> list[list[int]]:
        """One group of map images per distinct place among ``ids`` (rank order): the
        images around its best-ranked member, for a pooled PnP."""
        db = self.db
        h = self.st.hypotheses
        return [place_group(db, db.centres[s], db.axes[s], POOL_RADIUS_M, POOL_ANGLE_DEG,
                            POOL_STEP_M, h.pnp_pool_size)
                for s in distinct_places(db, ids, POOL_RADIUS_M, limit)]


class PooledPnP(_AfterRetrievedPnP):
    """Wide baseline: the matches of one retrieved place's images pooled in one PnP."""

    def wanted(self, search) -> bool:
        return super().wanted(search) and self.st.hypotheses.pnp_pool_size > 1

    def batches(self):
        with self.timer("init"):
            new = self.pnp(self.groups(self.first.refs, self.st.hypotheses.pnp_pool_seeds))
        yield new


class SpreadPnP(_AfterRetrievedPnP):
    """Aliasing: PnP against map images spread around the distinct retrieved places, while
    not settled, or while the best support is below ``SPREAD_BELOW_SUPPORT`` and the best
    ``SPREAD_CHECK`` references lie at more than one place."""

    def wanted(self, search) -> bool:
        return self.first.ran and (not search.settled or (
            search.best < SPREAD_BELOW_SUPPORT and self.split()))

    def split(self) -> bool:
        top = self.first.refs[:SPREAD_CHECK]
        return len(distinct_places(self.db, top, SPREAD_RADIUS_M, 2)) > 1

    def batches(self):
        st = self.st
        with self.timer("init"):
            spread = spread_references(self.db, self.first.refs, SPREAD_SEEDS, SPREAD_RADIUS_M,
                                       SPREAD_ANGLE_DEG, SPREAD_STEP_M,
                                       st.hypotheses.pnp_spread_max)
            new = self.pnp([[i] for i in spread])
        yield new


class DeepPnP(_AfterRetrievedPnP):
    """Retrieval missed: pooled PnP at up to ``deep_references // DEEP_RANKS_PER_PLACE``
    places further down its ranking (``deeper()``: those ranks)."""

    def __init__(self, first: RetrievedPnP, deeper: Callable[[], list[int]]):
        super().__init__(first)
        self.deeper = deeper

    def wanted(self, search) -> bool:
        return super().wanted(search) and self.st.hypotheses.pnp_pool_size > 1

    def batches(self):
        with self.timer("retrieve"):
            deep = self.deeper()
        with self.timer("init"):
            places = max(self.st.hypotheses.deep_references // DEEP_RANKS_PER_PLACE, 1)
            new = self.pnp(self.groups(deep, places)) if deep else []
        yield new


class RetrievedPoses(Source):
    """The fallback when nothing else made a start (no prior, no keypoints): the poses of the
    references (up to ``max_hypotheses``), each panned by ``pan_angles``. (The best
    reference's panned pose as an extra start after the PnP ones was a source too; it never
    changed a pose on tum-fr1-rpy, 7-Scenes-50, office, office off-path, office-moving or
    small: server/engine/README.md, "Ablation".)"""

    def __init__(self, prepared: "PreparedMap", refs: list[int], st: Any):
        self.prepared, self.refs, self.st = prepared, refs, st

    def wanted(self, search) -> bool:
        return not search.settled and not search.tried

    def batches(self):
        names, T = self.prepared.names, self.prepared.T_map_cam
        yield [Start("reference", panned(T[i], yaw), names[i], pan_deg=yaw)
               for i in self.refs[: self.st.hypotheses.max_hypotheses]
               for yaw in pan_angles(PAN_DEG, PAN_STEP_DEG)]


def sources(prepared: "PreparedMap", qm: "QueryMatches | None", camera: Camera, refs: list[int],
            deeper: Callable[[], list[int]], prior: "Prior | None", st: Any,
            timer: Timer) -> list[Source]:
    """The sources of starts of one query, in the order they are tried."""
    out: list[Source] = [PriorStart(prior)]
    if qm is not None:
        first = RetrievedPnP(PnPStarts(prepared, qm, camera, PNP_AGREE_M, PNP_AGREE_DEG),
                             refs, st, timer)
        out += [first, PooledPnP(first), SpreadPnP(first), DeepPnP(first, deeper)]
    return out + [RetrievedPoses(prepared, refs, st)]
