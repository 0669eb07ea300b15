"""Schemathesis over every operation of the published schema (in-process app, real engine):
at least 1,000 cases, no 5xx, no answer that violates the schema."""
from __future__ import annotations

import pytest

from reliability import fuzz, procs
from reliability.inproc import app_on, ingest


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory, archive):
    store = tmp_path_factory.mktemp("fuzz") / "store"
    with app_on(store, max_upload_bytes=1_000_000) as c:
        ingest(c, archive)  # one ready map, so map routes have something behind them
        # 120 per operation: ~1,700 cases over the 17 operations (200 gave 2,800 in 43 s idle,
        # 60 s on busy cores: the suite's margin under 15 minutes there)
        return fuzz.run_fuzz(c.app, procs.headers("admin"), cases_per_operation=120, seed=7)


def _viewer(label: str) -> bool:
    return label.split(" ", 1)[1].startswith("/viewer/")


@pytest.mark.slow
def test_fuzz_1000_cases_no_server_error(fuzzed):
    s = fuzzed.summary()
    assert fuzzed.cases >= 1000 and s["operations"] >= 9, s
    assert not fuzzed.server_errors, fuzzed.server_errors[:5]


@pytest.mark.slow
def test_fuzz_api_answers_match_schema(fuzzed):
    bad = [v for v in fuzzed.violations if not _viewer(v[0])]
    assert not bad, bad[:5]


@pytest.mark.slow
def test_fuzz_viewer_answers_match_schema(fuzzed):
    bad = [v for v in fuzzed.violations if _viewer(v[0])]
    assert not bad, bad[:5]
