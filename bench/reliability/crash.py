"""SIGKILL the server at random points of an upload or an ingest, then check the store.

One round: (1) with the server up, start an upload (streamed in small chunks, so it takes
a while) or let an upload finish and its ingest run (the engine's ``prepare_map`` is slowed
down); (2) SIGKILL the server after a random delay; (3) ``cloudvision store check --fix``
cleans leftovers, then the store must check clean; (4) restart; once resumed jobs end, every
map must be ``ready`` (files verify, localize answers 200) or ``failed`` (no files), and every
map that was ready before the kill is still ready; (5) a retried upload succeeds.
"""
from __future__ import annotations

import logging
import random
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from .procs import ServerProcess, headers, store_check

logger = logging.getLogger(__name__)
UPLOAD_CHUNK = 16 * 1024
UPLOAD_CHUNK_PAUSE_S = 0.02


@dataclass
class CrashRound:
    phase: str  # "upload" | "ingest"
    kill_after_s: float
    state_at_kill: str = ""  # the job's last state seen before the kill ("" = no job yet)
    problems: list = field(default_factory=list)


def _slow_body(data: bytes):
    for i in range(0, len(data), UPLOAD_CHUNK):
        yield data[i:i + UPLOAD_CHUNK]
        time.sleep(UPLOAD_CHUNK_PAUSE_S)


def _upload_in_background(base_url: str, data: bytes) -> dict:
    out: dict = {}

    def run() -> None:
        try:
            r = httpx.post(f"{base_url}/v1/maps", content=_slow_body(data), timeout=30,
                           headers={**headers("scout"), "Content-Type": "application/octet-stream"})
            out["status"] = r.status_code
            out["body"] = r.json()
        except httpx.HTTPError as exc:
            out["error"] = type(exc).__name__

    t = threading.Thread(target=run, daemon=True)
    t.start()
    out["thread"] = t
    return out


def _maps(base_url: str) -> list[dict]:
    r = httpx.get(f"{base_url}/v1/maps", headers=headers("robot"), timeout=10)
    r.raise_for_status()
    return r.json()["maps"]


def _wait_settled(base_url: str, timeout_s: float) -> list[dict]:
    """Maps once none is ``ingesting`` (resumed jobs ended), or the last list seen."""
    t0 = time.monotonic()
    while True:
        maps = _maps(base_url)
        if all(m["state"] != "ingesting" for m in maps) or time.monotonic() - t0 > timeout_s:
            return maps
        time.sleep(0.1)


def check_maps(server: ServerProcess, maps: list[dict], ready_before: set[str],
               image: bytes, camera: dict) -> list[str]:
    """The invariants of a settled store as seen through the API and on disk."""
    import json

    from cloudvision_vps.mapstore.format import verify_map
    from cloudvision_vps.server.engine import PreparedMap

    problems = []
    states = {m["map_id"]: m["state"] for m in maps}
    for m in maps:
        folder = server.store / "maps" / m["map_id"]
        if m["state"] == "ready":
            bad = verify_map(folder / "map")
            if bad:
                problems.append(f"ready map {m['map_id']}: files do not verify: {bad[:2]}")
            try:
                PreparedMap.load(folder / "prepared")
            except Exception as exc:  # noqa: BLE001
                problems.append(f"ready map {m['map_id']}: prepared map: {exc}")
            r = httpx.post(f"{server.base_url}/v1/maps/{m['map_id']}/localize",
                           headers=headers("robot"), timeout=30,
                           files={"image": ("q.png", image, "image/png")},
                           data={"request": json.dumps({"camera": camera})})
            if r.status_code != 200:
                problems.append(f"ready map {m['map_id']}: localize {r.status_code} {r.text[:200]}")
        elif m["state"] == "failed":
            if folder.exists():
                problems.append(f"failed map {m['map_id']} still has files at {folder}")
        else:
            problems.append(f"map {m['map_id']} is {m['state']} after the restart settled")
    for map_id in ready_before:
        if states.get(map_id) != "ready":
            problems.append(f"map {map_id} was ready before the kill, now "
                            f"{states.get(map_id, 'gone')}")
    return problems


def _findings(store_dir: Path) -> list:
    """``store check`` findings (read-only) other than unfinished jobs."""
    from cloudvision_vps.mapstore.store import LocalMapStore

    store = LocalMapStore(store_dir)
    try:
        return [f for f in store.check() if f.kind != "unfinished_job"]
    finally:
        store.close()


def crash_round(server: ServerProcess, archive: Path, phase: str, rng: random.Random,
                image: bytes, camera: dict, settle_s: float = 60.0,
                window: tuple[float, float] = (0.0, 1.2)) -> CrashRound:
    """One kill/restart round on a running ``server`` (left running on return). The kill
    comes after a random fraction in ``window`` of the phase's expected duration (the
    streamed upload; the slowed-down ``prepare_map`` of the ingest)."""
    ready_before = {m["map_id"] for m in _maps(server.base_url) if m["state"] == "ready"}
    data = archive.read_bytes()
    if phase == "upload":
        upload_s = (len(data) / UPLOAD_CHUNK) * UPLOAD_CHUNK_PAUSE_S
        kill_after = upload_s * rng.uniform(*window)
        t0 = time.monotonic()
        out = _upload_in_background(server.base_url, data)
    else:
        r = httpx.post(f"{server.base_url}/v1/maps", content=data, timeout=30,
                       headers={**headers("scout"), "Content-Type": "application/octet-stream"})
        r.raise_for_status()
        out = {"body": r.json()}
        kill_after = server.prepare_delay_s * rng.uniform(*window)
        t0 = time.monotonic()
    rnd = CrashRound(phase, round(kill_after, 3))
    time.sleep(max(0.0, kill_after - (time.monotonic() - t0)))
    job_id = (out.get("body") or {}).get("job", {}).get("job_id")
    if job_id:
        try:
            rnd.state_at_kill = httpx.get(f"{server.base_url}/v1/jobs/{job_id}",
                                          headers=headers("robot"), timeout=5).json()["state"]
        except (httpx.HTTPError, KeyError, ValueError):
            pass
    server.kill()
    if "thread" in out:
        out["thread"].join(30)

    rc, text = store_check(server.store, fix=True)
    if rc != 0:
        rnd.problems.append(f"store check --fix exited {rc}: {text[-500:]}")
    left = _findings(server.store)
    if left:
        rnd.problems.append(f"store not clean after check --fix: {left}")

    server.restart()
    maps = _wait_settled(server.base_url, settle_s)
    rnd.problems += check_maps(server, maps, ready_before, image, camera)
    rnd.problems += [f"after the restart settled: {f.kind} {f.path}: {f.detail}"
                     for f in _findings(server.store)]

    r = httpx.post(f"{server.base_url}/v1/maps", content=data, timeout=30,
                   headers={**headers("scout"), "Content-Type": "application/octet-stream"})
    if r.status_code != 202:
        rnd.problems.append(f"retried upload answered {r.status_code}: {r.text[:200]}")
        return rnd
    job_id = r.json()["job"]["job_id"]
    t0 = time.monotonic()
    state = ""
    while time.monotonic() - t0 < settle_s:
        state = httpx.get(f"{server.base_url}/v1/jobs/{job_id}", headers=headers("robot"),
                          timeout=5).json()["state"]
        if state in ("succeeded", "failed"):
            break
        time.sleep(0.1)
    if state != "succeeded":
        rnd.problems.append(f"retried upload's job ended {state!r}")
    return rnd


def run_crashes(store: Path, archive: Path, image: bytes, camera: dict, rounds: int,
                seed: int = 0, prepare_delay_s: float = 1.0,
                window: tuple[float, float] = (0.0, 1.2)) -> list[CrashRound]:
    """``rounds`` kill/restart rounds, alternating upload and ingest, on one store."""
    rng = random.Random(seed)
    results = []
    server = ServerProcess(store, prepare_delay_s=prepare_delay_s)
    try:
        server.start()
        for i in range(rounds):
            phase = ("upload", "ingest")[i % 2]
            rnd = crash_round(server, archive, phase, rng, image, camera, window=window)
            logger.info("crash round %d (%s, kill after %.2f s, job %s): %s", i, phase,
                        rnd.kill_after_s, rnd.state_at_kill or "-", rnd.problems or "ok")
            results.append(rnd)
        server.stop()
        rc, text = store_check(store)
        if rc != 0:
            results[-1].problems.append(f"final store check exited {rc}: {text[-500:]}")
    finally:
        server.kill()
        server.log_path.unlink(missing_ok=True)
    return results


__all__ = ["CrashRound", "crash_round", "run_crashes", "check_maps"]
