"""Client CLI commands through ``cloudvision_vps.cli.main.main`` against the fake API."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cloudvision_vps.cli.main import main
from cloudvision_vps.client import Client, cli, encode_png
from cloudvision_vps.client.posesfile import read_poses

from .asgi_sync import SyncASGITransport
from .conftest import ADMIN


@pytest.fixture
def use_fake(fake, monkeypatch):
    """Route the CLI's client into the fake app; checks the CLI passes --server/--api-key."""
    state, runner = fake
    seen = []

    def make_client(args):
        seen.append((args.server, args.api_key))
        return Client(args.server, args.api_key, transport=SyncASGITransport(runner), backoff=0)

    monkeypatch.setattr(cli, "make_client", make_client)
    return state, seen


def run(capsys, *argv):
    code = main([*argv, "--server", "http://testserver", "--api-key", ADMIN])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_map_commands(use_fake, capsys, toy_map_dir):
    state, seen = use_fake
    code, out, _ = run(capsys, "map", "upload", str(toy_map_dir), "--name", "office", "--wait", "-q")
    assert code == 0 and "ready" in out
    assert seen[-1] == ("http://testserver", ADMIN)
    (map_id,) = state.maps
    code, out, _ = run(capsys, "map", "list")
    assert code == 0 and map_id in out and "office" in out and "ready" in out
    code, out, _ = run(capsys, "map", "get", map_id)
    assert json.loads(out)["map_id"] == map_id
    job_id = next(iter(state.jobs))
    code, out, _ = run(capsys, "job", "wait", job_id, "-q")
    assert code == 0 and "succeeded" in out
    code, out, _ = run(capsys, "map", "delete", map_id)
    assert code == 0 and not state.maps
    code, _, err = run(capsys, "map", "get", map_id)
    assert code == 2 and "map_not_found" in err


def test_localize_writes_poses_file(use_fake, capsys, toy_map_dir, tmp_path):
    state, _ = use_fake
    run(capsys, "map", "upload", str(toy_map_dir), "--wait", "-q")
    (map_id,) = state.maps
    rng = np.random.default_rng(0)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    sizes = {"a.png": (40, 30), "b.png": (64, 48), "tiny.png": (4, 3)}
    for name, (w, h) in sizes.items():
        (imgs / name).write_bytes(encode_png(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)))
    (imgs / "broken.png").write_bytes(b"GIF89a not a png")
    out_file = tmp_path / "poses.txt"
    code, out, err = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:50,50,20,15",
                         str(imgs), "--out", str(out_file), "-q", "--image-format", "png")
    assert code == 0 and "localized 2/4" in out
    assert "tiny.png: too few inliers" in err and "broken.png" in err
    lines = out_file.read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == ["a.png", "b.png"]
    assert all(len(ln.split()) == 8 for ln in lines)
    poses = read_poses(out_file)
    for name, T in poses.items():
        w, h = sizes[name]  # width/height were read from each image's header
        np.testing.assert_allclose(T.t[:2], [w, h])
        np.testing.assert_allclose(T.t[2], (imgs / name).stat().st_size)
        np.testing.assert_allclose(T.quat_xyzw(), [0, 0, 0.6, 0.8], atol=1e-9)
    sent = {r["filename"]: r["request"]["camera"] for r in state.localize_requests}
    assert (sent["b.png"]["width"], sent["b.png"]["height"]) == (64, 48)
    assert "broken.png" not in sent  # its header was unreadable: never sent
    # explicit --width/--height override the header
    code, *_ = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:50,50,20,15",
                   str(imgs / "a.png"), "--width", "640", "--height", "480", "--out", str(out_file), "-q")
    assert code == 0 and read_poses(out_file)["a.png"].t[0] == 640


@pytest.mark.parametrize("spec, msg", [
    ("PINHOLE:1,2", "takes 4 params"), ("FISH:1,2,3", "MODEL one of"), ("525,525,3,3", "MODEL one of"),
])
def test_bad_camera_spec_is_a_user_error(use_fake, capsys, tmp_path, spec, msg):
    img = tmp_path / "x.png"
    img.write_bytes(encode_png(np.zeros((3, 4, 3), np.uint8)))
    code, _, err = run(capsys, "localize", "--map", "m1", "--camera", spec, str(img), "--out",
                       str(tmp_path / "p.txt"))
    assert code == 2 and msg in err


def test_missing_server_is_a_user_error(capsys, monkeypatch):
    monkeypatch.delenv("CLOUDVISION_URL", raising=False)
    assert main(["map", "list"]) == 2
    assert "CLOUDVISION_URL" in capsys.readouterr().err
