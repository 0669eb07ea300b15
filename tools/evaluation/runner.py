"""Run Table I rows over a query set.

    rows = evaluate(["retrieval", "ours", "sift"], queries, maps={"lidar": m, "raw": r})

Each row is built (its map ingested), run over every query, and dropped before the next one,
so only one prepared map is in memory at a time. Queries are decoded before the clock starts.
With ``negatives`` (images of another place), each row also runs on those, right after its
queries: any pose it returns there is a false positive.

Variants (``EvalOptions.variants``, A/B in one run, paired per query): ``{name: {row key:
options}}`` adds, right after each row it names, the same row built with those options on
top (EngineConfig overrides for the engine rows, SiftPnPConfig ones for ``sift``), keyed
``<row>@<name>``. The decoded database images and the retriever are shared with the base row.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

from cloudvision_vps.geometry import Pose

from .queries import QuerySet
from .results import QueryRecord, RowResult, retrieval_correct

log = logging.getLogger(__name__)

#: Table I rows, in table order, and the map each one needs.
ROWS: dict[str, str] = {
    "retrieval": "lidar",  # (only its database images and poses)
    "ours": "lidar",
    "raw": "raw",
    "sfm": "lidar",  # triangulated from the LiDAR map's database images and poses
    "sift": "lidar",
}


@dataclass
class EvalOptions:
    retriever: str = "auto"  # "auto" | "engine" | "onnx" | "thumbnail" (retrieval and SIFT rows)
    engine_options: dict = field(default_factory=dict)  # EngineConfig overrides
    sift: dict = field(default_factory=dict)  # SiftPnPConfig overrides
    sfm: dict = field(default_factory=dict)  # SfmConfig overrides
    variants: dict = field(default_factory=dict)  # {name: {row key: option overrides}}


ENGINE_ROWS = ("ours", "raw", "sfm")


def parse_variant(spec: str) -> tuple[str, dict]:
    """"wide:ours.preset=wide_baseline,sift.pnp_method=magsac" -> ("wide", {"ours":
    {"preset": "wide_baseline"}, "sift": {"pnp_method": "magsac"}}); values parsed as JSON
    when they parse."""
    import json

    name, sep, rest = spec.partition(":")
    if not sep or not name.strip() or not rest.strip():
        raise ValueError(f"variant must be NAME:ROW.KEY=VALUE[,ROW.KEY=VALUE...], got {spec!r}")
    out: dict = {}
    for item in rest.split(","):
        target, eq, value = item.partition("=")
        row, dot, key = target.strip().partition(".")
        if not eq or not dot or not key or row not in (*ENGINE_ROWS, "sift"):
            raise ValueError(f"variant {name!r}: {item!r} is not ROW.KEY=VALUE with ROW in "
                             f"{', '.join((*ENGINE_ROWS, 'sift'))}")
        try:
            v = json.loads(value)
        except json.JSONDecodeError:
            v = value
        out.setdefault(row, {})[key] = v
    return name.strip(), out


def parse_rows(spec: str | Sequence[str]) -> list[str]:
    """"ours,sift" -> ["ours", "sift"]; unknown names raise ValueError listing the valid ones."""
    keys = [k.strip() for k in (spec.split(",") if isinstance(spec, str) else spec) if k.strip()]
    bad = [k for k in keys if k not in ROWS]
    if bad or not keys:
        raise ValueError(f"unknown row(s) {bad or spec!r}; valid: {', '.join(ROWS)}")
    return list(dict.fromkeys(keys))


def run_row(row, queries: QuerySet, db_poses: dict[str, Pose],
            progress: Callable[[int, int], None] | None = None) -> RowResult:
    """Run one row over all queries. ``db_poses``: database image name -> T_map_cam (for
    retrieval recall@1)."""
    records = []
    for k, q in enumerate(queries.queries):
        image = q.load_rgb()
        t0 = time.perf_counter()
        try:
            T, info = row.localize(image, q.camera)
        except Exception as exc:  # a crash on one query is that query's failure, logged
            log.exception("%s: query %s raised", row.label, q.name)
            T, info = None, {"message": f"{type(exc).__name__}: {exc}"}
        latency = 1e3 * (time.perf_counter() - t0)
        refs = info.get("references") or []
        top1 = refs[0] if refs else None
        correct = None
        if q.T_map_cam is None:  # a negative: no ground truth, no retrieval verdict
            pass
        elif top1 is not None and top1 in db_poses:
            correct = retrieval_correct(db_poses[top1], q.T_map_cam)
        elif refs or "references" in info:
            correct = False
        records.append(QueryRecord(q.name, q.T_map_cam, T, latency, top1, correct, info))
        if progress:
            progress(k + 1, len(queries))
    return RowResult(row.key, row.label, records, getattr(row, "map_points", None))


def build_row(key: str, maps: dict, options: EvalOptions, cache: dict):
    """Build (ingest) one row. ``cache`` shares decoded images, the retriever and the engine
    between rows."""
    from .baselines.base import decode_image

    need = ROWS[key]
    if maps.get(need) is None:
        raise ValueError(f"row {key!r} needs the {need!r} map, which was not given")
    m = maps[need]
    if key in ("retrieval", "sift", "sfm") and "images" not in cache:
        cache["images"] = [decode_image(im.data, f"map image {im.name}") for im in m.images]
    if key in ("retrieval", "sift") and "retriever" not in cache:
        from .baselines.retrieval import make_retriever

        cache["retriever"] = make_retriever(options.retriever, options.engine_options).fit(cache["images"])
    if key in ("ours", "raw", "sfm") and "engine" not in cache:
        from .baselines.engine_row import make_engine

        cache["engine"] = make_engine(options.engine_options)
    if key == "retrieval":
        from .baselines.retrieval import RetrievalOnly

        return RetrievalOnly.from_map(m, cache["retriever"], cache["images"])
    if key == "sift":
        from .baselines.sift_pnp import SiftPnP, SiftPnPConfig

        return SiftPnP.from_map(m, cache["retriever"], SiftPnPConfig(**options.sift), cache["images"])
    from .baselines.engine_row import EngineRow

    if key == "sfm":
        from .baselines.sfm import SfmConfig, triangulate_map

        if "sfm_map" not in cache:
            cache["sfm_map"] = triangulate_map(m, SfmConfig(**options.sfm), cache["images"])
        return EngineRow("sfm", cache["engine"], cache["sfm_map"])
    return EngineRow(key, cache["engine"], m)


def evaluate(keys: Sequence[str], queries: QuerySet, maps: dict, options: EvalOptions | None = None,
             progress: Callable[[str, int, int], None] | None = None,
             negatives: QuerySet | None = None) -> list[RowResult]:
    """Build and run each row of ``keys`` (in table order) on ``queries`` (and ``negatives``).

    ``maps``: {"lidar": MapData, "raw": MapData | None}. Returns one RowResult per row, with
    ``metadata`` holding the ingest time and ``negatives`` the records on the negatives.
    """
    options = options or EvalOptions()
    order = [k for k in ROWS if k in set(keys)]
    cache: dict = {}
    results = []
    for key in order:
        t0 = time.perf_counter()
        row = build_row(key, maps, options, cache)
        ingest_s = time.perf_counter() - t0
        log.info("row %s: built in %.1f s; running %d queries", row.label, ingest_s, len(queries))
        db = {im.name: im.T_map_cam for im in maps[ROWS[key]].images}
        res = run_row(row, queries, db, (lambda i, n, k=key: progress(k, i, n)) if progress else None)
        res.metadata["ingest_s"] = ingest_s
        if negatives is not None and len(negatives):
            res.negatives = run_row(row, negatives, {}, None).records
        if key == "sfm":
            res.metadata["sfm_build"] = cache["sfm_map"].metadata.get("build")
        results.append(res)
        del row
        for name, per_row in options.variants.items():
            if key not in per_row:
                continue
            vopts = replace(options, variants={})
            if key == "sift":
                vopts = replace(vopts, sift={**options.sift, **per_row[key]})
            else:
                vopts = replace(vopts, engine_options={**options.engine_options, **per_row[key]})
            vcache = {k: v for k, v in cache.items() if k in ("images", "retriever", "sfm_map")}
            t0 = time.perf_counter()
            vrow = build_row(key, maps, vopts, vcache)
            vres = run_row(vrow, queries, db,
                           (lambda i, n, k=f"{key}@{name}": progress(k, i, n)) if progress else None)
            vres.key, vres.label = f"{key}@{name}", f"{vres.label} [{name}]"
            vres.metadata.update(ingest_s=time.perf_counter() - t0, variant_of=key, options=per_row[key])
            if negatives is not None and len(negatives):
                vres.negatives = run_row(vrow, negatives, {}, None).records
            results.append(vres)
            del vrow, vcache
    return results
