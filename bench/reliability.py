"""Reliability and security figures of the CloudVision server (GitHub issue 7).

    python bench/reliability.py --out docs/RELIABILITY.md            # full run (~10 min)
    python bench/reliability.py --quick --out docs/RELIABILITY.md    # short run (~3 min)

Runs, each against real servers (uvicorn on 127.0.0.1, real engine, temp stores):
load (8 SDK clients), overload (4x capacity, no retries), SIGKILL during upload/ingest,
one flipped byte per stored file kind, schemathesis fuzzing, and the hostile-input and
auth-matrix test files of tests/reliability. Writes a Markdown report.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from reliability import corrupt, crash, data, fuzz, issue17, load, procs  # noqa: E402
from reliability.inproc import app_on, ingest  # noqa: E402

logger = logging.getLogger("bench.reliability")


def run_load(tmp: Path, archive: Path, query: tuple[bytes, dict], seconds: float) -> dict:
    image, camera = query
    with procs.ServerProcess(tmp / "load-store") as srv:
        map_id = load.upload_ready(srv.base_url, procs.KEYS["scout"], archive)
        stats = load.run_clients(srv.base_url, procs.KEYS["robot"], map_id, image, camera,
                                 clients=8, duration_s=seconds, server_pid=srv.pid)
    return stats.summary()


def run_overload(tmp: Path, archive: Path, query: tuple[bytes, dict], seconds: float) -> dict:
    image, camera = query
    env = {"CLOUDVISION_MAX_INFLIGHT": "2", "CLOUDVISION_LOCALIZE_WORKERS": "2"}
    with procs.ServerProcess(tmp / "overload-store", env=env, localize_delay_ms=100) as srv:
        map_id = load.upload_ready(srv.base_url, procs.KEYS["scout"], archive)
        load.run_clients(srv.base_url, procs.KEYS["robot"], map_id, image, camera,
                         clients=2, duration_s=0.5)
        stats = load.run_clients(srv.base_url, procs.KEYS["robot"], map_id, image, camera,
                                 clients=8, duration_s=seconds, retries=0, timeout_s=10,
                                 server_pid=srv.pid, pause_s=0.02)
        log = srv.log_text()
    refused = [float(ms) for code, ms in re.findall(
        r"access: POST /v1/maps/\S+/localize (\d{3}) ([\d.]+)ms", log) if code == "503"]
    out = stats.summary()
    out["server_503_p99_ms"] = round(stats.pct(refused, 99), 2)
    out["server_503_max_ms"] = round(max(refused, default=float("nan")), 2)
    return out


def run_crash(tmp: Path, archive: Path, rounds: int) -> dict:
    image, camera = data.query()
    results = crash.run_crashes(tmp / "crash-store", archive, image, camera, rounds=rounds,
                                seed=0)
    problems = [f"{r.phase} @ {r.kill_after_s:.2f}s (job {r.state_at_kill or '-'}): {p}"
                for r in results for p in r.problems]
    return {"rounds": len(results),
            "upload_rounds": sum(r.phase == "upload" for r in results),
            "ingest_rounds": sum(r.phase == "ingest" for r in results),
            "clean_rounds": sum(not r.problems for r in results), "problems": problems}


def run_corruption(tmp: Path, archive: Path) -> dict:
    image, camera = data.query()
    store = tmp / "corrupt-store"
    with app_on(store) as c:
        ids = {kind: ingest(c, archive)[0] for kind in corrupt.KINDS}
        healthy = ingest(c, archive)[0]
    corrupt.corrupt_maps(store, ids)
    with app_on(store) as c:
        return corrupt.report(c, ids, healthy, image, camera, procs.headers("robot"))


def run_fuzz(tmp: Path, archive: Path, cases_per_operation: int) -> dict:
    with app_on(tmp / "fuzz-store", max_upload_bytes=1_000_000) as c:
        ingest(c, archive)
        stats = fuzz.run_fuzz(c.app, procs.headers("admin"), cases_per_operation, seed=1)
    out = stats.summary()
    out["violation_operations"] = sorted({v[0] for v in stats.violations})
    out["server_error_samples"] = stats.server_errors[:3]
    return out


def run_tests(files: list[str]) -> dict:
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-rA", *files]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
    lines = [ln for ln in r.stdout.splitlines()
             if re.match(r"^(PASSED|FAILED|XFAIL|XPASS|ERROR)", ln)]
    tail = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr[-300:]
    return {"summary": tail, "results": lines}


def render(fig: dict, command: str, elapsed_s: float) -> str:
    L, O, C, K, F = (fig[k] for k in ("load", "overload", "crash", "corruption", "fuzz"))
    md = [
        "# Reliability and security figures",
        "",
        f"Written by `{command}` on {time.strftime('%Y-%m-%d %H:%M')} "
        f"({platform.node() or 'host'}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}), {elapsed_s / 60:.1f} min. Every server is a real "
        "uvicorn process on 127.0.0.1 with the real engine and a temp store "
        "(bench/reliability/). Sections 0-2 run the real-size workload: 640x480 PNG queries "
        "on a map of 16 images of 640x480 and 20000 points (`make_toy_map`); sections 3-5 "
        "(the store's integrity and the API's contract, which do not depend on the size) the "
        "toy map (2000 points, 8 images of 160x120). The short versions of these runs are "
        "tests/reliability/. Timings on this shared machine are comparable within one run "
        "only: read the ratios, with the load average beside them.",
        "",
        "## 0. Hostile and slow clients (issue 17)",
        "",
        issue17.render_md(fig["issue17"]),
        "## 1. Load: 8 concurrent SDK clients (real-size workload)",
        "",
        "| duration | requests | errors | 503 | localized | throughput | p50 | p99 | max | "
        "server RSS start → max |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| {L['duration_s']} s | {L['requests']} | {sum(L['errors'].values())} "
        f"{L['errors'] or ''} | {L['overloaded_503']} | {L['localized']} | "
        f"{L['throughput_rps']} req/s | {L['p50_ms']} ms | {L['p99_ms']} ms | {L['max_ms']} ms | "
        f"{L['rss_start_mb']} → {L['rss_max_mb']} MB |",
        "",
        "## 2. Overload: 4x capacity (real-size workload)",
        "",
        "`CLOUDVISION_MAX_INFLIGHT=2`, 2 localize workers, engine slowed by 100 ms per query; "
        "8 SDK clients with `retries=0` (20 ms pause after each answer).",
        "",
        "| duration | requests | 200 | 503 | errors/timeouts | Retry-After | 503 answer p50 / p99 / "
        "max (client) | 503 p99 / max (server log) | 200 p50 / p99 | RSS start → max → end |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| {O['duration_s']} s | {O['requests']} | {O['ok']} | {O['overloaded_503']} | "
        f"{sum(O['errors'].values())} {O['errors'] or ''} | {O['retry_after_s']} s | "
        f"{O['overload_p50_ms']} / {O['overload_p99_ms']} / {O['overload_max_ms']} ms | "
        f"{O['server_503_p99_ms']} / {O['server_503_max_ms']} ms | {O['p50_ms']} / "
        f"{O['p99_ms']} ms | {O['rss_start_mb']} → {O['rss_max_mb']} → {O['rss_end_mb']} MB |",
        "",
        "Client-side times include the 8 client threads sharing the machine with the server.",
        "",
        "## 3. SIGKILL during upload and ingest",
        "",
        f"{C['rounds']} rounds ({C['upload_rounds']} during a streamed upload, "
        f"{C['ingest_rounds']} during ingest), kill at a random point; after each: "
        "`cloudvision store check --fix`, a clean check, restart, every map ready (files "
        "verify, localize 200) or failed (no files), maps ready before still ready, clean "
        "store once settled, a retried upload succeeds; a final `store check` after a "
        "graceful stop.",
        "",
        f"**{C['clean_rounds']} / {C['rounds']} rounds clean.**",
        "",
    ]
    md += [f"- {p}" for p in C["problems"]] or ["- no problem found"]
    md += ["", "## 4. Corruption: one flipped byte per stored file kind", "",
           "| kind | file | state after restart | reason | localize |", "|---|---|---|---|---|"]
    for kind, row in K.items():
        md.append(f"| {kind} | `{row['file']}` | {row['state']} | {row['message'] or '-'} | "
                  f"{row['localize']} |")
    md += ["", "Expected: `unhealthy`, a reason naming the file, localize 409; the healthy "
           "map `ready` and 200.", "",
           "## 5. Fuzzing (schemathesis, in-process app, admin key)", "",
           f"{F['cases']} cases over {F['operations']} operations (positive and negative "
           f"data): **{F['server_errors_5xx']} server errors (5xx), {F['schema_violations']} "
           f"answers violating the schema** (operations: {F['violation_operations'] or '-'}). "
           f"Statuses: {F['statuses']}.", ""]
    for title, key in (("6. Hostile inputs", "hostile"), ("7. Auth matrix and key leaks",
                                                           "auth")):
        md += [f"## {title}", "", f"`{fig[key]['summary']}`", ""]
        md += [f"- {ln}" for ln in fig[key]["results"]]
        md.append("")
    md += ["## Raw figures", "", "```json", json.dumps(fig, indent=1, default=str), "```", ""]
    return "\n".join(md)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None, help="Markdown report (default: stdout)")
    p.add_argument("--quick", action="store_true", help="short runs (minutes, not ten)")
    p.add_argument("--issue17", type=Path, default=None, metavar="JSON",
                   help="only the runs of issue 17 (slow and heavy clients, 32/64-client "
                        "overload on the real-size workload: reliability/issue17.py) -> JSON")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    for noisy in ("httpx", "cloudvision_vps", "reliability"):
        logging.getLogger(noisy).setLevel(logging.ERROR)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    quick = args.quick
    t0 = time.monotonic()
    if args.issue17 is not None:
        with tempfile.TemporaryDirectory(prefix="cloudvision-issue17-") as tmp_name:
            fig = issue17.run_all(Path(tmp_name), quick)
        fig["command"] = "python bench/reliability.py" + (" --quick" if quick else "") + \
            f" --issue17 {args.issue17}"
        fig["elapsed_min"] = round((time.monotonic() - t0) / 60, 1)
        args.issue17.write_text(json.dumps(fig, indent=1) + "\n")
        args.issue17.with_suffix(".md").write_text(issue17.render_md(fig))
        logger.info("wrote %s and its .md", args.issue17)
        return 0
    fig = {}
    command = "python bench/reliability.py" + (" --quick" if quick else "") + (
        f" --out {args.out}" if args.out else "")
    with tempfile.TemporaryDirectory(prefix="cloudvision-reliability-") as tmp_name:
        tmp = Path(tmp_name)
        archive = data.make_archive(tmp / "archives")
        real_archive, real_image, real_camera = issue17.real_size(tmp)
        real = (real_image, real_camera)

        def run_issue17():
            t = time.monotonic()
            out = issue17.run_all(tmp, quick)
            out["command"] = command
            out["elapsed_min"] = round((time.monotonic() - t) / 60, 1)
            return out

        steps = [
            ("issue17", run_issue17),
            ("load", lambda: run_load(tmp, real_archive, real, 5 if quick else 60)),
            ("overload", lambda: run_overload(tmp, real_archive, real, 5 if quick else 30)),
            ("crash", lambda: run_crash(tmp, archive, 4 if quick else 20)),
            ("corruption", lambda: run_corruption(tmp, archive)),
            ("fuzz", lambda: run_fuzz(tmp, archive, 200 if quick else 1600)),
            ("hostile", lambda: run_tests(["tests/reliability/test_hostile_inputs.py"])),
            ("auth", lambda: run_tests(["tests/reliability/test_auth_matrix.py"])),
        ]
        for name, step in steps:
            t = time.monotonic()
            fig[name] = step()
            logger.info("%s done in %.0f s", name, time.monotonic() - t)
    text = render(fig, command, time.monotonic() - t0)
    if args.out:
        args.out.write_text(text)
        logger.info("wrote %s", args.out)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
