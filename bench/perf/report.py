"""The Markdown report of a harness run (``table.md``, also printed): one table per section,
each with the load average it ran under, and a targets summary."""
from __future__ import annotations

from common import TARGETS, md_table, verdict


def _load(sec: dict) -> str:
    return f"load average {sec.get('loadavg_start', float('nan')):.1f} -> {sec.get('loadavg_end', float('nan')):.1f}"


def _acc(a: dict) -> tuple:
    return (a["median_t_cm"], a["median_r_deg"], 100 * a["recall"]["5cm_2deg"], a["failed"])


def latency_table(doc: dict) -> str:
    rows = []
    for name, sec in doc.get("latency", {}).items():
        rt, st = sec["round_trip_ms"], sec["stages_ms"]
        rows.append((name, rt["n"], rt["p50"], rt["p95"], rt["p99"], sec["server_total_ms"]["p50"],
                     *(st[k]["p50"] for k in ("decode", "retrieval", "features", "alignment", "verdict")),
                     *_acc(sec["accuracy"]), f"{sec['loadavg_start']:.1f}"))
    return md_table(["dataset", "n", "p50 ms", "p95 ms", "p99 ms", "server p50", "decode", "retrieval",
                     "features", "alignment", "verdict", "med. t cm", "med. r deg",
                     "(5cm,2°) %", "failed", "load"], rows)


def overhead_table(doc: dict) -> str:
    rows = []
    for name, sec in doc.get("overhead", {}).items():
        sdk, raw, srv = sec["sdk_round_trip_ms"], sec["raw_httpx_round_trip_ms"], sec["server_total_ms"]
        rows.append((name, sec["image_kb"], sdk["p50"], sdk["p95"], raw["p50"], srv["p50"],
                     sdk["p50"] - srv["p50"], f"{sec['loadavg_start']:.1f}"))
    return md_table(["dataset", "image KiB", "SDK round trip p50", "p95", "bare httpx p50",
                     "server decode+lookup p50", "HTTP + SDK p50", "load"], rows)


def throughput_table(doc: dict) -> str:
    sec = doc.get("throughput", {})
    rows = [(r["clients"], r["requests"], r["requests_per_s"], r["latency_ms"]["p50"],
             r["latency_ms"]["p95"], sum(r["errors"].values()), f"{r['loadavg_start']:.1f}")
            for r in sec.get("runs", [])]
    return md_table(["clients", "requests", "req/s", "p50 ms", "p95 ms", "errors", "load"], rows)


def scale_table(doc: dict) -> str:
    sec = doc.get("scale", {})
    rows = [(r["num_images"], r["retrieval_ms"]["p50"], r["faiss_search_ms"]["p50"],
             r["references_near_pose_ms"]["p50"], r["total_ms"]["p50"], r["total_ms"]["p95"],
             r["load_s"], r["map_rss_mb"], r["map_rss_mb"] / r["num_images"], r["disk_mb_per_image"],
             100 * r["accuracy"]["recall"]["5cm_2deg"], f"{r['loadavg']:.1f}")
            for r in sec.get("rows", [])]
    return md_table(["images", "retrieval p50 ms", "FAISS search ms", "refs near pose ms", "total p50 ms", "total p95 ms", "load s",
                     "map RSS MB", "RSS MB/image", "disk MB/image", "(5cm,2°) %", "load"], rows)


def ingest_table(doc: dict) -> str:
    rows = []
    for name, sec in doc.get("ingest", {}).items():
        inproc = doc.get("side_by_side", {}).get(name, {}).get("ours_ingest", {})
        rows.append((name, sec["num_images"], sec["seconds"], sec["s_per_image"],
                     inproc.get("s_per_image"), f"{sec['loadavg_start']:.1f}"))
    return md_table(["dataset", "images", "HTTP upload+ingest s", "s / image (HTTP)",
                     "s / image (engine only)", "load"], rows)


def side_table(doc: dict) -> str:
    rows = []
    for name, sec in doc.get("side_by_side", {}).items():
        for who in ("ours", "sift"):
            r = sec[who]
            rows.append((name, who, r["latency_ms"]["p50"], r["latency_ms"]["p95"], r["cpu_ms"]["p50"],
                         *_acc(r["accuracy"])))
        rt = sec["ratios"]
        rows.append((name, "ratio ours/sift", rt["latency_p50"], rt.get("latency_p95"),
                     rt["cpu_p50"], rt["median_t"], rt["median_r"], rt["recall_5cm_2deg"], None))
        if "dense_pass" in sec:
            d = sec["dense_pass"]
            rows.append((name, f"one dense pass {d['image_hw'][1]}x{d['image_hw'][0]}",
                         d["wall_ms"]["p50"], d["wall_ms"]["p95"], d["cpu_ms"]["p50"],
                         None, None, None, None))
            if "interleaved_cpu_ms" in d:
                rows.append((name, "the same pass after each query (CPU, the ratio's reference)",
                             None, None, d["interleaved_cpu_ms"]["p50"], None, None, None, None))
            if "engine_cpu_ms" in d:
                rows.append((name, f"the engine's dense pass (max side {d['engine_max_side']})",
                             d["engine_wall_ms"]["p50"], d["engine_wall_ms"]["p95"],
                             d["engine_cpu_ms"]["p50"], None, None, None, None))
    return md_table(["dataset", "pipeline", "p50 ms", "p95 ms", "CPU p50 ms", "med. t cm",
                     "med. r deg", "(5cm,2°) %", "failed"], rows)


def variants_table(doc: dict) -> str:
    rows = []
    for name, sec in doc.get("variants", {}).items():
        for v, r in sec.items():
            st = r["stages_ms"]
            rows.append((name, v, r["latency_ms"]["p50"], r["latency_ms"]["p95"], r["cpu_ms"]["p50"],
                         st["retrieval"]["p50"], st["features"]["p50"], st["alignment"]["p50"],
                         *_acc(r["accuracy"])))
    return md_table(["dataset", "setting", "p50 ms", "p95 ms", "CPU p50 ms", "retrieval",
                     "features", "alignment", "med. t cm", "med. r deg", "(5cm,2°) %", "failed"], rows)


def targets(doc: dict) -> list[tuple]:
    out = []
    for name, sec in doc.get("latency", {}).items():
        out.append((f"HTTP p50 ({name})", sec["round_trip_ms"]["p50"], "<= 100 ms",
                    verdict(sec["round_trip_ms"]["p50"], TARGETS["latency_p50_ms"])))
        out.append((f"HTTP p95 ({name})", sec["round_trip_ms"]["p95"], "<= 200 ms",
                    verdict(sec["round_trip_ms"]["p95"], TARGETS["latency_p95_ms"])))
    runs = doc.get("throughput", {}).get("runs", [])
    if runs:
        best = max(r["requests_per_s"] for r in runs)
        out.append(("throughput (best of clients)", best, ">= 15 req/s",
                    verdict(best, TARGETS["throughput_rps"], higher_is_better=True)))
    rows = doc.get("scale", {}).get("rows", [])
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        span = f"{a['num_images']} -> {b['num_images']} images"
        g = b["total_ms"]["p50"] / a["total_ms"]["p50"] - 1
        out.append((f"total latency growth {span} (%, whole queries: load noise)", 100 * g,
                    "<= +10 %", verdict(g, TARGETS["scale_latency_growth"])))
        # the calls whose work grows with the map, timed alone: retrieval once per query, the
        # pose-based reference search once per hypothesis (at least once)
        calls = ((b["retrieval_ms"]["p50"] - a["retrieval_ms"]["p50"])
                 + (b["references_near_pose_ms"]["p50"] - a["references_near_pose_ms"]["p50"]))
        gc = calls / a["total_ms"]["p50"]
        out.append((f"growth of the map-size-dependent calls {span} (% of the small map's p50)",
                    100 * gc, "<= +10 %", verdict(gc, TARGETS["scale_latency_growth"])))
        mb = rows[-1]["map_rss_mb"] / rows[-1]["num_images"]
        out.append((f"resident MB per image ({rows[-1]['num_images']}-image padded map)", mb, "<= 1 MB", verdict(mb, TARGETS["memory_per_image_mb"])))
    full = doc.get("scale", {}).get("full_density_mb_per_image")
    if full is not None:
        out.append(("MB per image at full density (disk payload + resident overhead)", full,
                    "<= 1 MB", verdict(full, TARGETS["memory_per_image_mb"])))
    for name, sec in doc.get("ingest", {}).items():
        out.append((f"ingest s/image ({name}, HTTP)", sec["s_per_image"], "<= 0.2 s",
                    verdict(sec["s_per_image"], TARGETS["ingest_s_per_image"])))
    for name, sec in doc.get("side_by_side", {}).items():
        r = sec["ratios"]
        out.append((f"p50 latency ours/SIFT ({name})", r["latency_p50"], "<= 0.7",
                    verdict(r["latency_p50"], TARGETS["latency_p50_vs_sift"])))
        if "latency_p95" in r:
            out.append((f"p95 latency ours/SIFT ({name})", r["latency_p95"], "<= 1.0",
                        verdict(r["latency_p95"], TARGETS["latency_p95_vs_sift"])))
        http = doc.get("latency", {}).get(name)
        if http:  # the server's round trip (HTTP, decode included) against the SIFT row in process
            for q in ("p50", "p95"):
                x = http["round_trip_ms"][q] / sec["sift"]["latency_ms"][q]
                out.append((f"HTTP {q} ours / SIFT {q} in process ({name})", x,
                            "<= 0.7" if q == "p50" else "<= 1.0",
                            verdict(x, TARGETS[f"latency_{q}_vs_sift"])))
        if "cpu_p50_vs_dense_pass" in r:
            out.append((f"engine CPU per query / one dense pass, p50 of the per-query ratios ({name})",
                        r["cpu_p50_vs_dense_pass"], "<= 1.5",
                        verdict(r["cpu_p50_vs_dense_pass"], TARGETS["cpu_vs_dense_pass"])))
        for key, what in (("cpu_p50_vs_dense_pass_p50s", "p50 / p50 of the passes after each query"),
                          ("cpu_p50_vs_dense_pass_once", "p50 / the pass timed once at the end")):
            if key in r:
                out.append((f"the same, {what} ({name})", r[key], "-", "(moves with the drift)"))
        if "ingest_s_per_image_vs_query_cpu" in r:
            out.append((f"ingest CPU per image / query CPU ({name})",
                        r["ingest_s_per_image_vs_query_cpu"], "<= 1.5",
                        verdict(r["ingest_s_per_image_vs_query_cpu"], TARGETS["ingest_vs_query_cpu"])))
    tp = doc.get("throughput", {})
    side = doc.get("side_by_side", {}).get(tp.get("dataset"))
    if tp.get("runs") and side:
        bound = 2000.0 / side["ours"]["cpu_ms"]["mean"]  # 2 cores, the engine's own CPU time
        best = max(r["requests_per_s"] for r in tp["runs"])
        out.append((f"throughput / CPU bound 2000/{side['ours']['cpu_ms']['mean']:.0f} ms "
                    f"({tp['dataset']})", best / bound, ">= 0.9",
                    verdict(best / bound, TARGETS["throughput_vs_cpu_bound"], higher_is_better=True)))
    return out


def render(doc: dict) -> str:
    m = doc["machine"]
    parts = [f"# CloudVision performance ({doc['mode']})", "",
             f"host {m['host']}, {m['cpus']} CPUs (affinity {m['affinity_cpus']}), Python {m['python']}, "
             f"load average at start {m['loadavg'][0]:.1f} / {m['loadavg'][1]:.1f} / {m['loadavg'][2]:.1f}, "
             f"engine options {doc['engine_options'] or 'default'}, server settings {doc['server_settings']}, "
             f"server processes {doc.get('replicas', 1)}", ""]
    sections = [
        ("1. HTTP localize latency (one client, ms; stages p50)", "latency", latency_table),
        ("1b. Cost of a request without the engine (memoising engine, ms)", "overhead", overhead_table),
        ("2. Throughput (concurrent SDK clients, one server)", "throughput", throughput_table),
        ("3. Scale (padded maps, in process, memory-mapped load)", "scale", scale_table),
        ("4. Ingest", "ingest", ingest_table),
        ("5. Side by side: ours vs SIFT + PnP-RANSAC (in process, same decoded queries)", "side_by_side", side_table),
        ("6. Settings measured (in process)", "variants", variants_table),
    ]
    for title, key, fn in sections:
        if doc.get(key):
            extra = ""
            sec = doc[key]
            if isinstance(sec, dict) and "loadavg_start" in sec:
                extra = f" ({_load(sec)})"
            parts += [f"## {title}{extra}", "", fn(doc), ""]
    prof = doc.get("profile")
    if prof:
        parts += [f"## Profile hot spots ({prof['dataset']}, {prof['queries']} queries, own time per query)", "",
                  md_table(["call", "ms / query", "share of profiled time"],
                           [(k, 1e3 * v["s_per_query"], f"{100 * v['share']:.0f} %")
                            for k, v in prof["hotspots"].items()]), ""]
    parts += ["## Targets", "", md_table(["what", "measured", "target", "verdict"], targets(doc)), ""]
    return "\n".join(parts)
