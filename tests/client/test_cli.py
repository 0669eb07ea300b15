"""Client CLI commands through ``cloudvision_vps.cli.main.main`` against the fake API."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cloudvision_vps.cli.main import main
from cloudvision_vps.client import Client, cli, encode_png
from cloudvision_vps.client.posesfile import read_poses
from cloudvision_vps.geometry import Camera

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


def _images(tmp_path, sizes):
    rng = np.random.default_rng(0)
    imgs = tmp_path / "imgs"
    imgs.mkdir(exist_ok=True)
    for name, (w, h) in sizes.items():
        (imgs / name).write_bytes(encode_png(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)))
    return imgs


@pytest.fixture
def map_id(use_fake, capsys, toy_map_dir):
    code, out, _ = run(capsys, "map", "upload", str(toy_map_dir), "--wait", "-q")
    assert code == 0
    return out.strip()


def test_map_commands(use_fake, capsys, toy_map_dir):
    state, seen = use_fake
    # -q prints the map id alone (for MAP_ID=$(cloudvision map upload -q ...))
    code, out, err = run(capsys, "map", "upload", str(toy_map_dir), "--name", "office", "--wait", "-q")
    (map_id,) = state.maps
    assert code == 0 and out == f"{map_id}\n" and err == ""
    assert seen[-1] == ("http://testserver", ADMIN)
    code, out, _ = run(capsys, "map", "upload", str(toy_map_dir), "--json")
    job = json.loads(out)
    assert code == 0 and job["map_id"] in state.maps and job["state"] in ("queued", "running", "succeeded")
    code, out, _ = run(capsys, "map", "list")
    assert code == 0 and map_id in out and "office" in out and "ready" in out
    code, out, _ = run(capsys, "map", "list", "--json")
    assert map_id in {m["map_id"] for m in json.loads(out)}
    code, out, _ = run(capsys, "map", "get", map_id)
    assert json.loads(out)["map_id"] == map_id
    job_id = next(iter(state.jobs))
    code, out, _ = run(capsys, "job", "wait", job_id, "-q")
    assert code == 0 and "succeeded" in out
    code, out, _ = run(capsys, "job", "wait", job_id, "--json")
    assert json.loads(out)["state"] == "succeeded"
    code, out, _ = run(capsys, "map", "delete", map_id, "--json")
    assert code == 0 and json.loads(out) == {"map_id": map_id, "deleted": True}
    code, _, err = run(capsys, "map", "get", map_id)
    assert code == 1 and "map_not_found" in err  # a runtime failure, not a usage error


def test_localize_png_as_is(use_fake, capsys, map_id, tmp_path):
    state, _ = use_fake
    sizes = {"a.png": (40, 30), "b.png": (64, 48), "tiny.png": (4, 3)}
    imgs = _images(tmp_path, sizes)
    (imgs / "broken.png").write_bytes(b"GIF89a not a png")
    out_file = tmp_path / "poses.txt"
    code, out, err = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:50,50,20,15",
                         str(imgs), "--out", str(out_file), "--image-format", "png")
    assert code == 0 and "localized 2/4" in out
    assert "tiny.png: too few inliers" in err and "broken.png" in err
    lines = out_file.read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == ["a.png", "b.png"]
    poses = read_poses(out_file)
    for name, T in poses.items():
        w, h = sizes[name]  # width/height were read from each image's header
        np.testing.assert_allclose(T.t, [w, h, (imgs / name).stat().st_size])  # sent as is
        np.testing.assert_allclose(T.quat_xyzw(), [0, 0, 0.6, 0.8], atol=1e-9)
    sent = {r["filename"]: r["request"]["camera"] for r in state.localize_requests}
    assert (sent["b.png"]["width"], sent["b.png"]["height"]) == (64, 48)
    assert "broken.png" not in sent  # its header was unreadable: never sent
    # explicit --width/--height override the header
    code, *_ = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:50,50,20,15",
                   str(imgs / "a.png"), "--width", "640", "--height", "480", "--out", str(out_file))
    assert code == 0 and read_poses(out_file)["a.png"].t[0] == 640


def test_localize_sends_jpeg_by_default_and_writes_results(use_fake, capsys, map_id, tmp_path):
    state, _ = use_fake
    imgs = _images(tmp_path, {"a.png": (40, 30), "tiny.png": (4, 3)})
    results = tmp_path / "results.jsonl"
    code, out, err = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:50,50,20,15",
                         str(imgs), "--results", str(results), "--json", "--jpeg-quality", "80")
    assert code == 0
    sent = state.localize_requests[-2]
    assert sent["filename"] == "a.jpg" and sent["image"][:3] == b"\xff\xd8\xff"
    lines = [json.loads(x) for x in out.splitlines()]  # stdout: only the JSON lines
    assert lines == [json.loads(x) for x in results.read_text().splitlines()]
    a, tiny = lines
    assert a["name"] == "a.png" and a["status"] == "localized" and a["confidence"] == 0.9
    assert len(a["covariance"]) == 36 and a["T_map_cam"]["translation"][2] == len(sent["image"])
    assert tiny["status"] == "not_localized" and tiny["covariance"] is None
    assert "localized 1/2" in err


def test_localize_exits_1_when_nothing_localized(use_fake, capsys, map_id, tmp_path):
    imgs = _images(tmp_path, {"tiny.png": (4, 3)})
    code, out, err = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:5,5,2,1.5",
                         str(imgs), "--out", str(tmp_path / "p.txt"))
    assert code == 1 and "no image localized" in err
    assert (tmp_path / "p.txt").read_text() == ""


@pytest.mark.parametrize("kind", ["json", "ros_yaml", "ros_echo", "colmap"])
def test_localize_camera_file(use_fake, capsys, map_id, tmp_path, kind):
    state, _ = use_fake
    imgs = _images(tmp_path, {"a.png": (40, 30)})
    want = Camera("OPENCV", 40, 30, [50.0, 51.0, 19.5, 14.5, 0.1, -0.05, 0.001, 0.002])
    f = tmp_path / "camera"
    if kind == "json":
        f.write_text(json.dumps(want.to_dict()))
    elif kind == "ros_yaml":  # camera_calibration_parsers' file
        f.write_text("image_width: 40\nimage_height: 30\ncamera_name: front\n"
                     "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [50, 0, 19.5, 0, 51, 14.5, 0, 0, 1]\n"
                     "distortion_model: plumb_bob\n"
                     "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.1, -0.05, 0.001, 0.002, 0]\n"
                     "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [48, 0, 20, 0, 0, 49, 15, 0, 0, 0, 1, 0]\n")
    elif kind == "ros_echo":  # ros2 topic echo --once /camera_info
        f.write_text("header:\n  stamp:\n    sec: 1\n    nanosec: 0\n  frame_id: cam\n"
                     "height: 30\nwidth: 40\ndistortion_model: plumb_bob\n"
                     "d:\n- 0.1\n- -0.05\n- 0.001\n- 0.002\n- 0.0\n"
                     "k:\n- 50.0\n- 0.0\n- 19.5\n- 0.0\n- 51.0\n- 14.5\n- 0.0\n- 0.0\n- 1.0\n"
                     "p: [48.0, 0.0, 20.0, 0.0, 0.0, 49.0, 15.0, 0.0, 0.0, 0.0, 1.0, 0.0]\n---\n")
    else:  # COLMAP: pixel centres at 0.5
        f.write_text("# Camera list\n1 OPENCV 40 30 50 51 20 15 0.1 -0.05 0.001 0.002\n")
    code, _, err = run(capsys, "localize", "--map", map_id, "--camera-file", str(f), str(imgs),
                       "--out", str(tmp_path / "p.txt"))
    assert code == 0, err
    sent = Camera.from_dict(state.localize_requests[-1]["request"]["camera"])
    assert sent == want
    if kind.startswith("ros"):  # an image_rect topic: P, no distortion
        code, _, err = run(capsys, "localize", "--map", map_id, "--camera-file", str(f),
                           "--rectified", str(imgs), "--out", str(tmp_path / "p.txt"))
        assert code == 0, err
        sent = Camera.from_dict(state.localize_requests[-1]["request"]["camera"])
        assert sent == Camera("PINHOLE", 40, 30, [48.0, 49.0, 20.0, 15.0])


def test_localize_tum_poses_with_time_stamps(use_fake, capsys, map_id, tmp_path):
    state, _ = use_fake
    imgs = _images(tmp_path, {"1305031102.175304.png": (40, 30), "x.png": (40, 30)})
    out_file = tmp_path / "est.tum"
    code, _, err = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:50,50,20,15",
                       str(imgs), "--out", str(out_file), "--poses-format", "tum")
    assert code == 2 and "x.png" in err and "--timestamps" in err  # before any request
    stamps = tmp_path / "rgb.txt"
    stamps.write_text("# timestamp filename\n1305031102.175304 rgb/1305031102.175304.png\n"
                      "1305031102.211214 rgb/x.png\n")
    code, _, err = run(capsys, "localize", "--map", map_id, "--camera", "PINHOLE:50,50,20,15",
                       str(imgs), "--out", str(out_file), "--poses-format", "tum",
                       "--timestamps", str(stamps))
    assert code == 0, err
    poses = read_poses(out_file, "tum")
    assert sorted(poses) == [1305031102.175304, 1305031102.211214]
    assert state.localize_requests[-1]["request"]["timestamp"] == 1305031102.211214


@pytest.mark.parametrize("argv, msg", [
    (["--camera", "PINHOLE:1,2"], "takes 4 params"), (["--camera", "FISH:1,2,3"], "MODEL one of"),
    (["--camera", "525,525,3,3"], "MODEL one of"),
    (["--camera", "PINHOLE:5,5,2,1", "--width", "4"], "both --width and --height"),
    (["--camera", "PINHOLE:5,5,2,1", "--rectified"], "go with --camera-file"),
    (["--camera-file", "/nonexistent.yaml"], "cannot read the camera file"),
    (["--camera", "PINHOLE:5,5,2,1", "--jpeg-quality", "0"], "1..100"),
])
def test_bad_arguments_are_usage_errors(use_fake, capsys, tmp_path, argv, msg):
    img = tmp_path / "x.png"
    img.write_bytes(encode_png(np.zeros((3, 4, 3), np.uint8)))
    code, _, err = run(capsys, "localize", "--map", "m1", *argv, str(img), "--out",
                       str(tmp_path / "p.txt"))
    assert code == 2 and msg in err
    assert not use_fake[0].localize_requests  # nothing was sent


def test_localize_needs_an_output(use_fake, capsys, tmp_path):
    img = tmp_path / "x.png"
    img.write_bytes(encode_png(np.zeros((3, 4, 3), np.uint8)))
    code, _, err = run(capsys, "localize", "--map", "m1", "--camera", "PINHOLE:5,5,2,1", str(img))
    assert code == 2 and "--out" in err


def test_missing_server_is_a_usage_error(capsys, monkeypatch):
    monkeypatch.delenv("CLOUDVISION_URL", raising=False)
    assert main(["map", "list"]) == 2
    assert "CLOUDVISION_URL" in capsys.readouterr().err


def test_connection_refused_is_a_runtime_error(capsys):
    code = main(["map", "list", "--server", "http://127.0.0.1:9", "--api-key", "k", "-q"])
    assert code == 1 and "error:" in capsys.readouterr().err
