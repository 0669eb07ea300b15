"""``cloudvision demo``: the whole product on one machine, with nothing downloaded.

The recipe (each step skips work already on disk with the same parameters):

1. generate the synthetic world (scout KITTI recording + robot run with ground truth);
2. build the map from the scout recording;
3. start a real server on loopback (subprocess, temporary store, generated API keys);
4. upload the map through the SDK and wait for the ingest job;
5. localize the robot run through the SDK;
6. score it (``cloudvision_vps.geometry.metrics``), write results JSON, poses and a plot;
7. stop the server (also on error or Ctrl-C), unless ``keep_server``.
"""
from __future__ import annotations

import json
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from cloudvision_vps.geometry import Camera, Pose, pose_errors, recall_table
from cloudvision_vps.localserver import LocalServer

log = logging.getLogger(__name__)

#: (metres, degrees) thresholds of the demo's table.
DEMO_THRESHOLDS = ((0.01, 1.0), (0.02, 2.0), (0.05, 2.0), (0.05, 5.0), (0.25, 2.0))
STAMP_VERSION = 1


@dataclass
class DemoOptions:
    workdir: Path = Path("runs/demo")
    max_queries: int | None = None  # evenly spaced subset of the robot run
    keep_server: bool = False
    preset: str = "small"
    seed: int = 0
    progress: bool = True
    server_timeout_s: float = 180.0  # start-up (models, readiness)
    ingest_timeout_s: float = 1800.0


# --------------------------------------------------------------------------- cached steps
def _stamp_ok(stamp: Path, params: dict, *required: Path) -> bool:
    try:
        return json.loads(stamp.read_text()) == params and all(p.exists() for p in required)
    except (OSError, ValueError):
        return False


def world_params(preset: str, seed: int) -> dict:
    """What identifies a generated world (its stamp): a new generator version regenerates."""
    from cloudvision_vps.world.generate import GENERATOR_VERSION  # numpy-only at import

    return {"step": "world", "preset": preset, "seed": seed, "version": STAMP_VERSION,
            "generator_version": GENERATOR_VERSION}


def ensure_world(out: Path, preset: str, seed: int) -> Path:
    """The synthetic world at ``out`` (generated unless already there with these params)."""
    params = world_params(preset, seed)
    stamp = out.parent / f"{out.name}.stamp.json"
    if _stamp_ok(stamp, params, out / "robot" / "poses.txt", out / "scout"):
        log.info("reusing the world in %s", out)
        return out
    from cloudvision_vps.world import generate_world  # heavy: open3d

    stamp.unlink(missing_ok=True)
    shutil.rmtree(out, ignore_errors=True)
    generate_world(preset, out, seed=seed)
    stamp.write_text(json.dumps(params))
    return out


def ensure_map(scout: Path, out: Path, world_stamp: dict) -> Path:
    """The map built from the scout recording (rebuilt unless built from this world)."""
    params = {"step": "map", "world": world_stamp, "version": STAMP_VERSION, "calibration": "off",
              "pose_check": False}
    stamp = out.parent / f"{out.name}.stamp.json"
    if _stamp_ok(stamp, params, out / "manifest.json"):
        log.info("reusing the map in %s", out)
        return out
    from cloudvision_vps.mapstore.build import BuildOptions, build_map  # heavy: open3d, cv2
    from cloudvision_vps.mapstore.format import write_map
    from cloudvision_vps.mapstore.readers import read_recording

    stamp.unlink(missing_ok=True)
    # The built-in world's camera and poses are exact by construction, so the calibration
    # refinement (on by default for real recordings: `map build --calibration auto`) is measured
    # to change nothing here (held-out 0.26 -> 0.26 px on `small`, ~45 s of the demo) and the
    # pose check (`--no-pose-check`) measures the LiDAR's noise only (2.0 mm / 0.03 deg on
    # `small`, 31 of the map build's 38 s).
    m = build_map(read_recording(scout, "kitti"),
                  BuildOptions(progress=False, calibration="off", pose_check=False))
    write_map(m, out, overwrite=True)
    stamp.write_text(json.dumps(params))
    return out


# --------------------------------------------------------------------------- queries and scores
def select_queries(names: list[str], max_queries: int | None) -> list[str]:
    """All names, or ``max_queries`` of them evenly spaced along the run."""
    if max_queries is None or max_queries >= len(names):
        return list(names)
    if max_queries < 1:
        raise ValueError(f"max_queries must be >= 1, got {max_queries}")
    idx = np.unique(np.linspace(0, len(names) - 1, max_queries).round().astype(int))
    return [names[i] for i in idx]


def score(per_query: list[dict]) -> dict:
    """Accuracy table, failure count and latency percentiles of the per-query records."""
    et = [q["error_t_m"] for q in per_query]
    er = [q["error_r_deg"] for q in per_query]
    table = recall_table(et, er, DEMO_THRESHOLDS)
    lat = np.array([q["latency_ms"] for q in per_query], dtype=np.float64)
    return {
        "num_queries": len(per_query),
        "not_localized": sum(not q["localized"] for q in per_query),
        "median_t_cm": table["median_t_m"] * 100.0,
        "median_r_deg": table["median_r_deg"],
        "recall": table["recall"],
        "latency_ms": {"p50": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
                       "p95": float(np.percentile(lat, 95)) if len(lat) else float("nan")},
    }


def format_table(summary: dict) -> str:
    rows = [("queries", f"{summary['num_queries']}"),
            ("median translation error", f"{summary['median_t_cm']:.2f} cm"),
            ("median rotation error", f"{summary['median_r_deg']:.3f} deg")]
    for (t, r), (key, v) in zip(DEMO_THRESHOLDS, summary["recall"].items()):
        rows.append((f"recall @ ({t * 100:g} cm, {r:g} deg)", f"{100 * v:.1f} %"))
    rows += [("not localized", f"{summary['not_localized']}"),
             ("latency p50 / p95", f"{summary['latency_ms']['p50']:.0f} / "
                                   f"{summary['latency_ms']['p95']:.0f} ms")]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def plot_cumulative(per_query: list[dict], path: Path) -> Path:
    """Cumulative distribution of translation (cm) and rotation (deg) errors, as PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy; no global backend
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.6), dpi=100)
    FigureCanvasAgg(fig)
    n = max(len(per_query), 1)
    for ax, key, scale, unit, floor, cap, marks in (
        (fig.add_subplot(1, 2, 1), "error_t_m", 100.0, "cm", 1.0, 25.0, (1, 2, 5, 25)),
        (fig.add_subplot(1, 2, 2), "error_r_deg", 1.0, "deg", 0.5, 5.0, (1, 2, 5)),
    ):
        e = np.sort([q[key] * scale for q in per_query if np.isfinite(q[key])])
        # zoom on the errors seen (at least `floor`, at most `cap`); failures never reach 100 %
        lim = min(cap, max(floor, 1.15 * float(e[-1]) if len(e) else floor))
        ax.step(np.concatenate([[0.0], e, [lim]]),
                np.concatenate([np.arange(len(e) + 1), [len(e)]]) / n * 100, where="post")
        for m in marks:
            if m <= lim:
                ax.axvline(m, color="grey", lw=0.8, ls="--")
        ax.set_xlim(0, lim)
        ax.set_ylim(0, 100)
        ax.set_xlabel(f"{'translation' if unit == 'cm' else 'rotation'} error ({unit})")
        ax.set_ylabel("queries localized within (%)")
        ax.grid(alpha=0.3)
    fig.suptitle(f"CloudVision demo: {len(per_query)} queries")
    fig.tight_layout()
    fig.savefig(path)
    return path


# --------------------------------------------------------------------------- the recipe
def run_demo(opt: DemoOptions, say: Callable[[str], None] = lambda s: None) -> dict:
    """Run the demo; -> the results document (also written to ``workdir/results.json``).

    ``say`` receives one line per step (the CLI prints them).
    """
    from cloudvision_vps.client import Client
    from cloudvision_vps.client.posesfile import read_poses, write_poses

    t_start = time.perf_counter()
    work = Path(opt.workdir)
    work.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    say(f"[1/5] synthetic world '{opt.preset}' (seed {opt.seed}) in {work / 'world'}")
    world = ensure_world(work / "world", opt.preset, opt.seed)
    timings["world_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say(f"[2/5] map from the scout recording -> {work / 'map'}")
    map_dir = ensure_map(world / "scout", work / "map", world_params(opt.preset, opt.seed))
    timings["map_s"] = time.perf_counter() - t0

    robot = world / "robot"
    camera = Camera.from_dict(json.loads((robot / "camera.json").read_text()))
    truth = read_poses(robot / "poses.txt")
    stamps = _read_times(robot / "times.txt")
    names = select_queries(list(truth), opt.max_queries)

    store = Path(tempfile.mkdtemp(prefix="store-", dir=work))
    server = LocalServer(store, work / "server.log", opt.server_timeout_s)
    try:
        t0 = time.perf_counter()
        say("[3/5] starting the server on loopback")
        server.start()
        timings["server_start_s"] = time.perf_counter() - t0
        say(f"      {server.url} (log: {server.log_path})")

        t0 = time.perf_counter()
        say("[4/5] uploading the map and waiting for ingest")
        with Client(server.url, server.keys["admin"], timeout=120.0) as admin:
            job = admin.upload_map(map_dir, name=f"demo-{opt.preset}")
            job = admin.wait_for_job(job, timeout=opt.ingest_timeout_s, poll=0.5)
        timings["ingest_s"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        say(f"[5/5] localizing {len(names)} robot images")
        per_query = _localize_all(server, job.map_id, robot, names, camera, truth, stamps,
                                  opt.progress)
        timings["localize_s"] = time.perf_counter() - t0
    finally:
        if opt.keep_server and server.proc is not None and server.proc.poll() is None:
            say(f"server left running at {server.url} (pid {server.proc.pid}, store {store}); "
                f"admin key {server.keys['admin']}")
        else:
            server.stop()
            shutil.rmtree(store, ignore_errors=True)

    summary = score(per_query)
    write_poses(work / "poses.txt", [(q["name"], Pose.from_quat_xyzw(q["q_xyzw"], q["t"]))
                                     for q in per_query if q["localized"]])
    plot = plot_cumulative(per_query, work / "cumulative_error.png")
    timings["total_s"] = time.perf_counter() - t_start
    doc = {"preset": opt.preset, "seed": opt.seed, "map_id": job.map_id, "summary": summary,
           "timings": timings, "queries": per_query, "plot": str(plot),
           "poses": str(work / "poses.txt")}
    (work / "results.json").write_text(json.dumps(_finite(doc), indent=1, allow_nan=False))
    return doc


def _read_times(path: Path) -> dict[str, float]:
    if not path.exists():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2:
            out[parts[0]] = float(parts[1])
    return out


def _localize_all(server: LocalServer, map_id: str, robot: Path, names: list[str],
                  camera: Camera, truth: dict[str, Pose], stamps: dict[str, float],
                  progress: bool) -> list[dict]:
    from tqdm import tqdm

    from cloudvision_vps.client import Client, CloudVisionError

    out = []
    with Client(server.url, server.keys["robot"], timeout=60.0) as client:
        for name in tqdm(names, desc="localize", unit="img", disable=not progress):
            t0 = time.perf_counter()
            rec = {"name": name, "localized": False, "message": ""}
            try:
                r = client.localize(map_id, robot / "images" / name, camera,
                                    timestamp=stamps.get(name))
            except CloudVisionError as exc:  # counted as a failure, never skipped
                r, rec["message"] = None, f"{type(exc).__name__}: {exc}"
            rec["latency_ms"] = 1e3 * (time.perf_counter() - t0)
            est = r.T_map_cam if r is not None and r.localized else None
            rec["error_t_m"], rec["error_r_deg"] = pose_errors(est, truth[name])
            if r is not None:
                rec.update(localized=r.localized, message=r.message, confidence=r.confidence,
                           server_ms=r.timings_ms.get("total"), references=r.references)
            if est is not None:
                rec.update(t=est.t.tolist(), q_xyzw=est.quat_xyzw().tolist())
            out.append(rec)
    return out


def _finite(v):
    """JSON-able copy: numpy scalars to Python, non-finite floats (failed queries) to null."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v
