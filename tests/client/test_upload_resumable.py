"""The SDK's resumable upload against the real app under uvicorn (fake engine): the first
part's connection is cut mid-body, the SDK asks the server where to resume and finishes."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import httpx
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

from cloudvision_vps.client import Client  # noqa: E402
from cloudvision_vps.localserver import free_port, start_process, stop_process  # noqa: E402

SERVER_TESTS = Path(__file__).resolve().parents[1] / "server"
sys.path.insert(0, str(SERVER_TESTS.parent))
from server.fakes import API_KEYS, KEYS, query_image  # noqa: E402


def big_archive(folder: Path, num_images: int = 4) -> Path:
    """A valid map of noisy 640x480 images: several MiB, so a part spans many chunks."""
    import numpy as np

    from cloudvision_vps.geometry import Camera, Pose
    from cloudvision_vps.mapstore.format import DatabaseImage, MapData, pack_map, write_map

    cam = Camera.pinhole(640, 480, 500.0, 500.0, 319.5, 239.5)
    points = np.random.default_rng(0).uniform(-1, 1, (50, 3)).astype(np.float32) + np.float32([0, 0, 4])
    images = [DatabaseImage(name=f"{i:06d}.png", camera=cam, T_map_cam=Pose(np.eye(3), [0.1 * i, 0, 0]),
                            data=query_image(640, 480, value=i + 1), timestamp=float(i))
              for i in range(num_images)]
    indptr = np.arange(0, 10 * (num_images + 1), 10, dtype=np.int64)
    indices = np.concatenate([np.arange(10, dtype=np.int32) + i for i in range(num_images)])
    m = MapData(points=points, images=images, covis_indptr=indptr, covis_indices=indices,
                metadata={"source": "test"})
    write_map(m, folder / "big-map")
    return pack_map(folder / "big-map", folder / "big.zip")


@pytest.fixture
def base_url(tmp_path):
    port = free_port()
    env = {**os.environ, "CLOUDVISION_STORE_DIR": str(tmp_path / "store"), "OMP_NUM_THREADS": "1",
           "CLOUDVISION_API_KEYS": json.dumps(API_KEYS)}
    base = f"http://127.0.0.1:{port}"
    proc = start_process([sys.executable, str(SERVER_TESTS / "serve_fake.py"), str(port)], base,
                         tmp_path / "server.log", 60, env=env)
    try:
        yield base
    finally:
        stop_process(proc)


def test_resumable_upload_survives_a_cut_connection(base_url, tmp_path):
    archive = big_archive(tmp_path)
    size = archive.stat().st_size
    assert size > 3 * (1 << 20)
    seen, cut = [], []

    def progress(sent, total):
        seen.append(sent)
        if not cut and sent > size // 2:  # the network dies half-way through the first part
            cut.append(sent)
            raise httpx.WriteError("simulated: connection lost")

    with Client(base_url, KEYS["scout"], backoff=0.05) as c:
        job = c.upload_map(archive, name="resumed", progress=progress, resumable=True,
                           part_size=size)
        done = c.wait_for_job(job, timeout=30, poll=0.05)
        info = c.get_map(job.map_id)
        assert done.state == "succeeded" and info.name == "resumed" and info.num_images == 4
        assert cut and seen[-1] == size
        # resumed, not restarted: after the cut, sending began past the start again
        after = seen[seen.index(cut[0]) + 1:]
        assert after and 0 < after[0] <= cut[0]
        # the same idempotency key again: the same map, no second one
        again = c.upload_map(archive, resumable=True, idempotency_key="k-1")
        twice = c.upload_map(archive, idempotency_key="k-1")
        assert twice.map_id == again.map_id
        assert len(c.list_maps()) == 2
