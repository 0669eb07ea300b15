"""Initial poses from PnP against a spatially spread set of references, deduplicated.

Repetitive scenes (a corridor whose doors, lights and panels repeat every metre) alias: a
database image one period away from the query looks like the query, and PnP against it
returns a pose one period off, with as many inliers as the truth. Retrieval cannot tell
these images apart, so the retrieved references are widened with map images spread around
the best of them (at least ``step_m`` apart, up to ``radius_m`` away): some of them see the
query's place from near its pose and give the right PnP pose. The PnP poses are then
clustered (poses that agree are one hypothesis, the one with most inliers speaks for it)
and ranked by inliers; the dense alignment and its support decide among the few best.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cloudvision_vps.geometry import Pose

from . import retrieve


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
