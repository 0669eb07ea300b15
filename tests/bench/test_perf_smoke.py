"""Smoke test of the performance harness (bench/perf/run.py): the whole harness runs in its
tiny mode on the shared 7-Scenes frames, against a real loopback server, and writes a
well-formed report. No timing thresholds: only that every section produced its numbers."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
RUN = REPO / "bench" / "perf" / "run.py"


def _engine_missing() -> str | None:
    try:
        from cloudvision_vps.server.engine.networks import resolve_model

        for kind in ("dense_features", "global_descriptor"):
            resolve_model("default", kind)
    except (ImportError, FileNotFoundError, KeyError, ValueError) as exc:
        return f"engine models not available: {type(exc).__name__}: {exc}"
    return None


def test_harness_tiny_mode(tmp_path, shared_data):
    reason = _engine_missing()
    if reason:
        pytest.skip(reason)
    frames = shared_data / "7scenes-redkitchen-50"
    if not frames.is_dir():
        pytest.skip(f"{frames} not found")
    out = tmp_path / "out"
    cmd = [sys.executable, str(RUN), "--tiny", "--datasets", "7scenes", "--7scenes", str(frames),
           "--cache", str(tmp_path / "cache"), "--clients", "1,2", "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, env=env, cwd=tmp_path)  # a hang guard
    assert proc.returncode == 0, proc.stderr[-3000:]

    doc = json.loads((out / "results.json").read_text())
    assert doc["mode"] == "tiny" and len(doc["machine"]["loadavg"]) == 3
    lat = doc["latency"]["7scenes"]
    assert lat["round_trip_ms"]["n"] == 2 and lat["round_trip_ms"]["p50"] > 0
    assert set(lat["stages_ms"]) == {"decode", "retrieval", "features", "alignment", "verdict"}
    assert all(lat["stages_ms"][s]["p50"] > 0 for s in ("decode", "features", "alignment"))
    assert lat["accuracy"]["n"] == 2 and math.isfinite(lat["loadavg_start"])
    ovh = doc["overhead"]["7scenes"]
    assert ovh["sdk_round_trip_ms"]["n"] == 3 * 2 and ovh["server_total_ms"]["p50"] > 0
    assert doc["replicas"] == 1 and not doc.get("errors")
    runs = doc["throughput"]["runs"]
    assert [r["clients"] for r in runs] == [1, 2]
    assert all(r["requests"] >= 2 * r["clients"] and r["requests_per_s"] > 0 for r in runs)
    assert doc["ingest"]["7scenes"]["num_images"] == 5 and doc["ingest"]["7scenes"]["s_per_image"] > 0
    side = doc["side_by_side"]["7scenes"]
    assert side["ours"]["latency_ms"]["n"] == side["sift"]["latency_ms"]["n"] == 2
    assert side["ratios"]["latency_p50"] > 0 and side["ratios"]["latency_p95"] > 0
    assert side["dense_pass"]["cpu_ms"]["n"] == 10 and side["dense_pass"]["image_hw"] == [480, 640]
    # the reference pass timed after each query (2 queries), and the ratio against it
    assert side["dense_pass"]["interleaved_cpu_ms"]["n"] == 2
    assert all(q["reference_cpu_ms"] > 0 for q in side["ours"]["queries"])
    q = side["ours"]["queries"]
    assert side["ratios"]["cpu_p50_vs_dense_pass"] == pytest.approx(
        (q[0]["cpu_ms"] / q[0]["reference_cpu_ms"] + q[1]["cpu_ms"] / q[1]["reference_cpu_ms"]) / 2)
    assert side["ratios"]["cpu_p50_vs_dense_pass_p50s"] == pytest.approx(
        side["ours"]["cpu_ms"]["p50"] / side["dense_pass"]["interleaved_cpu_ms"]["p50"])
    assert side["ratios"]["cpu_p50_vs_dense_pass_once"] > 0
    assert side["ratios"]["ingest_s_per_image_vs_query_cpu"] > 0
    assert [r["num_images"] for r in doc["scale"]["rows"]] == [20, 40]
    assert all(r["load_s"] > 0 and r["map_rss_mb"] > 0 for r in doc["scale"]["rows"])
    assert "default" in doc["variants"]["7scenes"]
    assert doc["profile"]["hotspots"]["onnx_run"]["s_per_query"] > 0

    table = (out / "table.md").read_text()
    assert table.strip() in proc.stdout
    for title in ("HTTP localize latency", "Throughput", "Scale", "Ingest", "Side by side", "Targets",
                  "one dense pass", "throughput / CPU bound", "engine CPU per query / one dense pass"):
        assert title in table
    assert (out / "profile.txt").read_text().count("function calls") >= 1
    assert not list((tmp_path / "cache").glob("scale-work*")), "scale maps left on disk"


def test_padding_keeps_the_real_map(tmp_path):
    """pad_prepared: the real images come first, unchanged; the synthetic ones are consistent."""
    import numpy as np

    sys.path.insert(0, str(REPO / "bench" / "perf"))
    try:
        import scale
    finally:
        sys.path.remove(str(REPO / "bench" / "perf"))
    from cloudvision_vps.geometry import Camera, Pose
    from cloudvision_vps.server.engine import PreparedMap
    from cloudvision_vps.server.engine.retrieve import build_index

    rng = np.random.default_rng(1)
    m, r, k = 3, 10, 4
    desc = rng.standard_normal((m, 8)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    pm = PreparedMap(
        names=["a", "b", "c"], cameras=[Camera.pinhole(64, 48, 50, 50, 32, 24)] * m,
        T_map_cam=[Pose(np.eye(3), np.zeros(3))] * m, points=rng.random((20, 3), np.float32),
        descriptors=desc, index=build_index(desc), strides=(1, 4),
        ref_indptr=np.arange(0, m * r + 1, r), ref_point_ids=rng.integers(0, 20, m * r).astype(np.int32),
        ref_features=[rng.random((m * r, 5)).astype(np.float16), rng.random((m * r, 3)).astype(np.float16)],
        ref_conf=rng.random((m * r, 2)).astype(np.float16),
        kp_indptr=np.arange(0, m * k + 1, k), kp_xyz=rng.random((m * k, 3), np.float32),
        kp_desc=rng.random((m * k, 16)).astype(np.float32))
    padded = scale.pad_prepared(pm, 50, ref_per_image=6, kp_per_image=2)
    padded.check()
    assert padded.num_images == 50 and padded.names[:3] == ["a", "b", "c"]
    assert padded.index.ntotal == 50
    np.testing.assert_array_equal(padded.descriptors[:m], pm.descriptors)
    np.testing.assert_array_equal(padded.ref_features[1][: m * r], pm.ref_features[1])
    assert int(padded.ref_indptr[-1]) == m * r + 47 * 6 and int(padded.kp_indptr[-1]) == m * k + 47 * 2
    assert np.min(np.linalg.norm(np.stack([T.t for T in padded.T_map_cam[m:]]), axis=1)) >= 1000
    folder = padded.save(tmp_path / "p")
    assert PreparedMap.load(folder).num_images == 50
    with pytest.raises(ValueError, match="below the real map"):
        scale.pad_prepared(pm, 2)
