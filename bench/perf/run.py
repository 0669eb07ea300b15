"""CloudVision performance benchmarks (issue 8): latency, throughput, scale, ingest, the
SIFT + PnP-RANSAC side by side, a profile and measured settings.

    python bench/perf/run.py [--quick] [--out DIR]

Prints a Markdown table and writes ``DIR/results.json``, ``DIR/table.md`` and
``DIR/profile.txt`` (default DIR: ``bench/perf/results``). Synthetic worlds and built maps are
cached in ``--cache`` (``/tmp/cv-bench-worlds``; the first run generates the world, ~1 min).
Everything runs on 127.0.0.1 and on the CPU; the load average is recorded with every section.
``--quick`` uses fewer queries, shorter throughput runs, maps up to 10k images and fewer
settings; ``--tiny`` is the smoke test's mode (seconds, numbers meaningless).
"""
from __future__ import annotations

import argparse
import ast
import logging
import os
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import common  # noqa: E402
from data import DEFAULT_7SCENES, DEFAULT_CACHE, DEFAULT_TUM, load_datasets  # noqa: E402

log = logging.getLogger("bench.perf")

SECTIONS = ("latency", "throughput", "ingest", "overhead", "side_by_side", "profile", "variants", "scale",
            "workers")
MODES = {  # queries per dataset, throughput seconds per client count, scale sizes, variants
    "full": {"queries": None, "tp_seconds": 20.0, "scale": [1000, 10000, 100000], "variants": "all",
             "profile_queries": 10, "scale_queries": 10},
    "quick": {"queries": 8, "tp_seconds": 8.0, "scale": [1000, 10000], "variants": "quick",
              "profile_queries": 4, "scale_queries": 4},
    "tiny": {"queries": 2, "tp_seconds": 0.5, "scale": [20, 40], "variants": ["default"],
             "profile_queries": 1, "scale_queries": 1,
             # the real sets' maps without the pose check and the calibration refinement (the
             # smoke test's numbers are meaningless; 15.6 -> 8.4 s for the 7-Scenes map)
             "map_build": {"pose_check": False, "calibration": "off"}},
}


def _kv(items: list[str], what: str) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"{what} {item!r}: expected KEY=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k] = v
    return out


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="fewer queries / sizes / settings")
    mode.add_argument("--tiny", action="store_true", help="smoke-test mode (seconds)")
    ap.add_argument("--out", type=Path, default=HERE / "results", help="output folder")
    ap.add_argument("--datasets", default="world,7scenes,tum",
                    help="comma list of world (small), office (generated on first use, ~5 min), "
                         "7scenes, tum (the real sets are skipped when absent)")
    ap.add_argument("--sections", default=",".join(s for s in SECTIONS if s != "workers"),
                    help=f"comma list of {', '.join(SECTIONS)} (default: all but workers)")
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="worlds / maps cache folder")
    ap.add_argument("--7scenes", dest="seven_scenes", type=Path, default=None,
                    help=f"7-Scenes frames (default {DEFAULT_7SCENES}; skipped if absent)")
    ap.add_argument("--tum", type=Path, default=None,
                    help=f"TUM RGB-D fr1-rpy protocol folder (default {DEFAULT_TUM}; skipped if absent)")
    ap.add_argument("--max-queries", type=int, default=None, help="override the mode's query count")
    ap.add_argument("--clients", default="1,2,4,8", help="throughput client counts")
    ap.add_argument("--scale-sizes", default=None, help="comma list of map sizes (images)")
    ap.add_argument("--scale-ref-per-image", type=int, default=32)
    ap.add_argument("--scale-kp-per-image", type=int, default=8)
    ap.add_argument("--variants", default=None, help="comma list of tuning.VARIANTS names")
    ap.add_argument("--engine-option", action="append", default=[], metavar="KEY=VALUE",
                    help="EngineConfig override for every section (server and in process)")
    ap.add_argument("--server-setting", action="append", default=[], metavar="KEY=VALUE",
                    help="server setting, e.g. localize_workers=1 (CLOUDVISION_<KEY>)")
    ap.add_argument("--replicas", type=int, default=1,
                    help="server processes sharing the socket and store (HTTP sections)")
    ap.add_argument("--workers-configs", default="1x2,1x1,2x1,2x2", metavar="WxT,...",
                    help="section workers: serve --workers W with engine num_threads T")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s: %(message)s")
    for name in ("httpx", "httpcore"):
        logging.getLogger(name).setLevel(logging.WARNING)
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # the servers it starts (read at load)
    # this process: numpy is loaded already, so the variable no longer reaches its BLAS; the
    # engine (and the SIFT + PnP row beside it) run on one BLAS thread as the server does
    from cloudvision_vps.server.engine.networks import limit_blas_threads
    limit_blas_threads()
    mode_name = "tiny" if args.tiny else "quick" if args.quick else "full"
    mode = dict(MODES[mode_name])
    if args.max_queries:
        mode["queries"] = args.max_queries
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = sorted(set(sections) - set(SECTIONS))
    if bad:
        raise SystemExit(f"unknown section(s) {bad}; valid: {', '.join(SECTIONS)}")
    engine_options = _kv(args.engine_option, "--engine-option")
    server_settings = {"max_inflight": 64, **_kv(args.server_setting, "--server-setting")}
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    doc = {"mode": mode_name, "machine": common.machine(), "command": " ".join(sys.argv),
           "engine_options": engine_options, "server_settings": server_settings,
           "stage_groups": common.STAGE_GROUPS, "targets": common.TARGETS}

    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731 - progress lines
    say(f"[perf] mode {mode_name}, load average {common.loadavg():.1f}; preparing datasets")
    datasets, skipped = load_datasets([s.strip() for s in args.datasets.split(",") if s.strip()],
                                      args.cache, args.seven_scenes or DEFAULT_7SCENES,
                                      required=args.seven_scenes is not None or args.tum is not None,
                                      tum=args.tum or DEFAULT_TUM,
                                      build_options=mode.get("map_build"))
    datasets = [d.subset(mode["queries"]) for d in datasets]
    doc["datasets"] = {d.name: {"map": str(d.map_dir), "queries": len(d.queries),
                                "database_images": d.num_db_images} for d in datasets}
    doc["skipped"] = skipped
    for reason in skipped:
        say(f"[perf] skipped {reason}")

    doc["_out"] = args.out
    if {"latency", "throughput", "ingest"} & set(sections):
        guarded(doc, "http", say, http_sections, doc, datasets, sections, engine_options,
                server_settings, mode, args, say)
    if "workers" in sections:
        import workers

        def workers_section():
            doc["workers"] = workers.compare(
                datasets[0], workers.parse_configs(args.workers_configs),
                [int(c) for c in args.clients.split(",") if c.strip()], mode["tp_seconds"],
                {k: v for k, v in engine_options.items() if k != "num_threads"},
                server_settings, say)
            say("[perf] workers:\n" + workers.table(doc["workers"]))
        guarded(doc, "workers", say, workers_section)
    if "overhead" in sections:
        guarded(doc, "overhead", say, overhead_section, doc, datasets, engine_options,
                server_settings, say)
    if {"side_by_side", "profile", "variants", "scale"} & set(sections):
        inproc_sections(doc, datasets, sections, engine_options, mode, args, say)
    del doc["_out"]
    (args.out / "results.partial.json").unlink(missing_ok=True)

    doc["wall_s"] = time.perf_counter() - t_start
    doc["loadavg_end"] = list(os.getloadavg())
    from report import render

    table = render(doc)
    common.write_json(args.out / "results.json", doc)
    (args.out / "table.md").write_text(table + "\n")
    if "profile" in doc:
        (args.out / "profile.txt").write_text(doc["profile"]["tottime"] + "\n\n" + doc["profile"]["cumulative"])
    print(table)
    say(f"[perf] done in {doc['wall_s']:.0f} s -> {args.out}")
    for err in doc.get("errors", []):
        say(f"[perf] section {err['section']} failed: {err['error'][:300]}")
    return 1 if doc.get("errors") else 0


def guarded(doc: dict, what: str, say, fn, *args):
    """Run one section; an exception is recorded in ``doc["errors"]`` (the run goes on and
    exits 1 at the end) instead of losing the sections already measured."""
    import traceback

    try:
        return fn(*args)
    except Exception as exc:  # one failing section must not lose the others
        say(f"[perf] {what} FAILED: {type(exc).__name__}: {str(exc)[:500]}")
        doc.setdefault("errors", []).append({"section": what, "error": f"{type(exc).__name__}: {exc}",
                                             "traceback": traceback.format_exc()[-4000:]})
        return None
    finally:
        if "_out" in doc:
            common.write_json(doc["_out"] / "results.partial.json",
                              {k: v for k, v in doc.items() if k != "_out"})


def http_sections(doc, datasets, sections, engine_options, server_settings, mode, args, say) -> None:
    import http_bench
    from server import BenchServer

    say("[perf] starting the server on 127.0.0.1")
    with BenchServer(engine_options, server_settings) as srv:
        maps = {}
        for ds in datasets:
            say(f"[perf] ingest {ds.name} ({ds.num_db_images} images) over HTTP")
            ing = http_bench.ingest(srv, ds)
            maps[ds.name] = ing["map_id"]
            doc.setdefault("ingest", {})[ds.name] = ing
        for _ in range(args.replicas - 1):
            say("[perf] starting a replica on the same socket")
            doc.setdefault("replica_pids", []).append(srv.add_replica())
        doc["replicas"] = args.replicas
        if "latency" in sections:
            for ds in datasets:
                say(f"[perf] latency {ds.name}: {len(ds.queries)} queries")
                res = guarded(doc, f"latency:{ds.name}", say, http_bench.latency, srv, maps[ds.name],
                              ds.queries)
                if res is not None:
                    doc.setdefault("latency", {})[ds.name] = res
        if "throughput" in sections:
            ds = datasets[0]
            runs = []
            for n in [int(c) for c in args.clients.split(",") if c.strip()]:
                say(f"[perf] throughput {ds.name}: {n} clients, {mode['tp_seconds']:g} s")
                res = guarded(doc, f"throughput:{n}", say, http_bench.throughput, srv, maps[ds.name],
                              ds.queries, n, mode["tp_seconds"])
                if res is not None:
                    runs.append(res)
            doc["throughput"] = {"dataset": ds.name, "runs": runs}


def overhead_section(doc, datasets, engine_options, server_settings, say) -> None:
    import http_bench
    from server import BenchServer

    say("[perf] HTTP overhead: server with a memoising engine")
    with BenchServer(engine_options, server_settings, memo=True) as srv:
        for ds in datasets:
            map_id, _ = srv.upload(ds.map_dir, name=f"bench-memo-{ds.name}")
            doc.setdefault("overhead", {})[ds.name] = http_bench.overhead(srv, map_id, ds.queries)


def inproc_sections(doc, datasets, sections, engine_options, mode, args, say) -> None:
    import inproc
    import tuning
    from cloudvision_vps.mapstore.format import read_map
    from cloudvision_vps.server.engine import Localizer

    loc = Localizer.from_config(engine_options)
    doc["engine_config"] = loc.config.to_dict()
    for k, ds in enumerate(datasets):
        map_data = read_map(ds.map_dir)
        say(f"[perf] {ds.name}: engine ingest in process")
        prepared = guarded(doc, f"prepare:{ds.name}", say, inproc.prepare, loc, map_data)
        if prepared is None:
            continue
        pm, ingest = prepared
        items = inproc.decoded(ds.queries)
        if "side_by_side" in sections:
            say(f"[perf] {ds.name}: ours vs SIFT + PnP-RANSAC, {len(items)} queries")

            def side(ds=ds, pm=pm, items=items, map_data=map_data, ingest=ingest):
                ours = inproc.run_engine(loc, pm, items, reference_pass=True)
                sift = inproc.run_sift(map_data, items, engine_options)
                dense = inproc.dense_pass(loc, items)
                dense["interleaved_cpu_ms"] = ours["reference_cpu_ms"]
                r = inproc.ratios(ours, sift)
                # issue #18's ratios, all from this one run. The CPU one per query, against
                # the dense pass timed right after it (the speed of the machine drifts within
                # a run), then its median; beside it the ratios of the p50s, against those
                # passes and against the pass timed once at the end
                q = ours["queries"]
                r["cpu_p50_vs_dense_pass"] = float(statistics.median(
                    [x["cpu_ms"] / x["reference_cpu_ms"] for x in q]))
                r["cpu_p50_vs_dense_pass_p50s"] = ours["cpu_ms"]["p50"] / ours["reference_cpu_ms"]["p50"]
                r["cpu_p50_vs_dense_pass_once"] = ours["cpu_ms"]["p50"] / dense["cpu_ms"]["p50"]
                r["ingest_s_per_image_vs_query_cpu"] = (
                    1e3 * ingest["cpu_s_per_image"] / ours["cpu_ms"]["p50"])
                doc.setdefault("side_by_side", {})[ds.name] = {
                    "ours": ours, "sift": sift, "ours_ingest": ingest, "dense_pass": dense,
                    "ratios": r}
            guarded(doc, f"side_by_side:{ds.name}", say, side)
        if "profile" in sections and k == 0:
            say(f"[perf] {ds.name}: profile")
            prof = guarded(doc, "profile", say, tuning.profile_engine, loc, pm,
                           items[: mode["profile_queries"]])
            if prof is not None:
                doc["profile"] = {"dataset": ds.name, **prof}
        if "variants" in sections and (k == 0 or mode["variants"] == "all"):
            names = (args.variants.split(",") if args.variants else
                     list(tuning.VARIANTS) if mode["variants"] == "all" else
                     list(tuning.QUICK_VARIANTS) if mode["variants"] == "quick" else mode["variants"])
            say(f"[perf] {ds.name}: {len(names)} settings")
            res = guarded(doc, f"variants:{ds.name}", say, tuning.measure_variants, map_data, items,
                          names, loc, pm)
            if res is not None:
                doc.setdefault("variants", {})[ds.name] = res
        if "scale" in sections and k == 0:
            guarded(doc, "scale", say, scale_section, doc, ds, pm, loc, mode, args, say)
        del pm


def scale_section(doc, ds, pm, loc, mode, args, say) -> None:
    import shutil

    import scale

    sizes = ([int(s) for s in args.scale_sizes.split(",")] if args.scale_sizes else mode["scale"])
    if any(n < pm.num_images for n in sizes):  # (the tiny mode's sizes on a bigger map)
        say(f"[perf] scale: sizes below the real map's {pm.num_images} images are added to it")
        sizes = [n if n >= pm.num_images else pm.num_images + n for n in sizes]
    work = args.cache / "scale-work"
    real = work / "real"
    shutil.rmtree(real, ignore_errors=True)
    pm.save(real)
    payload = scale.real_payload_mb_per_image(real, pm.num_images)
    shutil.rmtree(real, ignore_errors=True)
    say(f"[perf] scale on {ds.name}: sizes {sizes}")
    try:  # the child gets the full config, so that it matches the prepared map exactly
        rows = scale.measure(pm, sizes, work, ds.subset(mode["scale_queries"]).queries,
                             loc.config.to_dict(), args.scale_ref_per_image, args.scale_kp_per_image)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    sec = {"dataset": ds.name, "real_images": pm.num_images, "rows": rows,
           "real_payload_mb_per_image": payload}
    if len(rows) >= 2:  # resident overhead per added image, between the smallest and largest
        a, b = rows[0], rows[-1]
        over = (b["map_rss_mb"] - a["map_rss_mb"]) / max(b["num_images"] - a["num_images"], 1)
        sec["rss_overhead_mb_per_image"] = over
        sec["full_density_mb_per_image"] = payload + over
    doc["scale"] = sec


if __name__ == "__main__":
    raise SystemExit(main())
