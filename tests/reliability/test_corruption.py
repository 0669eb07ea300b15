"""One flipped byte per kind of stored file: detected on load (checksums), that map reported
unhealthy with a reason naming the file, the other maps keep serving."""
from __future__ import annotations

import pytest

from reliability import corrupt, procs
from reliability.inproc import app_on, ingest


@pytest.fixture(scope="module")
def corrupted(tmp_path_factory, archive, query):
    """A store with one map per corrupted kind plus one healthy map, restarted -> report."""
    store_dir = tmp_path_factory.mktemp("corrupt") / "store"
    with app_on(store_dir) as c:
        ids = {kind: ingest(c, archive)[0] for kind in corrupt.KINDS}
        healthy = ingest(c, archive)[0]
        states = {m["map_id"]: m["state"] for m in c.get(
            "/v1/maps", headers=procs.headers("robot")).json()["maps"]}
    assert set(states.values()) == {"ready"}, states
    corrupt.corrupt_maps(store_dir, ids)
    image, camera = query
    with app_on(store_dir) as c:
        return corrupt.report(c, ids, healthy, image, camera, procs.headers("robot"))


def test_other_maps_keep_serving(corrupted):
    assert corrupted["healthy"]["state"] == "ready"
    assert corrupted["healthy"]["localize"] == 200
    assert all(row["localize"] != 500 for row in corrupted.values()), corrupted


@pytest.mark.parametrize("kind", sorted(corrupt.KINDS))
def test_corruption_detected_on_load(corrupted, kind):
    row = corrupted[kind]
    assert row["state"] == "unhealthy", row
    assert row["file"].split("/")[-1] in row["message"], row
    assert row["localize"] == 409, row
