"""``cloudvision demo``: its scoring, caching and (slow) the whole run end to end."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from cloudvision_vps import demo
from cloudvision_vps.geometry import Pose


def test_select_queries_spreads_evenly():
    names = [f"{i:06d}.png" for i in range(40)]
    assert demo.select_queries(names, None) == names
    assert demo.select_queries(names, 100) == names
    sel = demo.select_queries(names, 5)
    assert sel == ["000000.png", "000010.png", "000020.png", "000029.png", "000039.png"]
    with pytest.raises(ValueError, match="max_queries"):
        demo.select_queries(names, 0)


def test_score_counts_failures_as_infinite_errors(tmp_path):
    q = [{"name": "a", "localized": True, "error_t_m": 0.004, "error_r_deg": 0.2, "latency_ms": 10.0},
         {"name": "b", "localized": True, "error_t_m": 0.03, "error_r_deg": 1.5, "latency_ms": 30.0},
         {"name": "c", "localized": True, "error_t_m": 0.2, "error_r_deg": 1.0, "latency_ms": 20.0},
         {"name": "d", "localized": False, "error_t_m": math.inf, "error_r_deg": math.inf,
          "latency_ms": 40.0}]
    s = demo.score(q)
    assert s["num_queries"] == 4 and s["not_localized"] == 1
    assert s["recall"] == {"1cm_1deg": 0.25, "2cm_2deg": 0.25, "5cm_2deg": 0.5, "5cm_5deg": 0.5,
                           "25cm_2deg": 0.75}
    assert s["median_t_cm"] == pytest.approx(11.5)
    assert s["latency_ms"]["p50"] == pytest.approx(25.0)
    table = demo.format_table(s)
    assert re.search(r"recall @ \(5 cm, 2 deg\) +50\.0 %", table) and "not localized" in table
    png = demo.plot_cumulative(q, tmp_path / "cdf.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert demo._finite({"x": [math.inf, np.float32(1.5)]}) == {"x": [None, 1.5]}


def test_world_is_reused_only_with_the_same_parameters(tmp_path, monkeypatch):
    import cloudvision_vps.world as world

    calls = []

    def fake_generate(preset, out, seed=0):
        calls.append((preset, seed))
        (out / "robot").mkdir(parents=True)
        (out / "robot" / "poses.txt").write_text("")
        (out / "scout").mkdir()
        return out

    monkeypatch.setattr(world, "generate_world", fake_generate)
    out = tmp_path / "world"
    demo.ensure_world(out, "small", 0)
    demo.ensure_world(out, "small", 0)
    assert calls == [("small", 0)]
    demo.ensure_world(out, "small", 1)  # other seed: regenerated
    assert calls == [("small", 0), ("small", 1)]
    (out / "robot" / "poses.txt").unlink()  # damaged: regenerated
    demo.ensure_world(out, "small", 1)
    assert len(calls) == 3


def _engine_available() -> bool:
    try:
        from cloudvision_vps.server.engine import Localizer  # noqa: F401
        from cloudvision_vps.world import generate_world  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.slow
@pytest.mark.skipif(not _engine_available(), reason="needs the world generator and the engine")
def test_demo_end_to_end(tmp_path):
    lines = []
    doc = demo.run_demo(demo.DemoOptions(workdir=tmp_path, max_queries=6, progress=False),
                        say=lines.append)
    s = doc["summary"]
    assert s["num_queries"] == 6 and len(doc["queries"]) == 6
    assert s["not_localized"] < 6, doc["queries"]
    assert s["recall"]["25cm_2deg"] > 0.5
    assert (tmp_path / "cumulative_error.png").stat().st_size > 1000
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["summary"]["num_queries"] == 6
    estimates = (tmp_path / "poses.txt").read_text().splitlines()
    assert len(estimates) == 6 - s["not_localized"]
    # the server was stopped and its temporary store removed
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("store-")]
    # a second run reuses the world and the map (the steps run_demo starts with): their files
    # are not written again
    kept = [tmp_path / "world" / "robot" / "poses.txt", tmp_path / "map" / "manifest.json"]
    before = [p.stat().st_mtime_ns for p in kept]
    opt = demo.DemoOptions(workdir=tmp_path)
    world = demo.ensure_world(tmp_path / "world", opt.preset, opt.seed)
    assert demo.ensure_map(world / "scout", tmp_path / "map",
                           demo.world_params(opt.preset, opt.seed)) == tmp_path / "map"
    assert [p.stat().st_mtime_ns for p in kept] == before
