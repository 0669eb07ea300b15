"""Unit tests of the world's parts: texture lookup, lightmap, trajectories, mounts, CLI."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.world import lightmap
from cloudvision_vps.world.sensors import LidarSpec, camera_mount
from cloudvision_vps.world.textures import TextureSampler, make_seamless
from cloudvision_vps.world.trajectory import LoopPath, arc_positions, clear_lateral

pytest.importorskip("cv2")


def test_texture_bilinear_and_wrap():
    S = 16
    atlas = np.zeros((2, S, S, 3), np.uint8)
    atlas[0] = 200
    atlas[1, :, : S // 2] = 255                 # left half white, right half black
    ts = TextureSampler(atlas)
    lin = (200 / 255) ** 2.2
    c = ts.sample(np.zeros(3, int), np.array([0.1, 3.7, -2.2]), np.array([0.5, -0.3, 9.9]))
    assert np.allclose(c, lin, atol=1e-5)
    # texel centres are at (k + 0.5) / S; halfway between texel 7 (white) and 8 (black) -> 0.5
    u = np.array([7.5 / S, 8.0 / S, 8.5 / S, 1.0 + 7.5 / S])
    c = ts.sample(np.ones(4, int), u, np.full(4, 0.5))[:, 0]
    assert np.allclose(c, [1.0, 0.5, 0.0, 1.0], atol=1e-5)
    # u = 0 lies between the last texel (black) and the first (white): wraps around
    assert np.isclose(ts.sample(np.ones(1, int), np.zeros(1), np.full(1, 0.5))[0, 0], 0.5, atol=1e-5)
    # a large footprint averages a fine checkerboard (mip levels), texel size keeps it sharp
    chk = np.zeros((1, 64, 64, 3), np.uint8)
    chk[0][(np.add.outer(np.arange(64), np.arange(64)) % 2) == 0] = 255
    cs = TextureSampler(chk)
    u, v = np.full(1, 10.5 / 64), np.full(1, 20.5 / 64)
    assert np.isclose(cs.sample(np.zeros(1, int), u, v, np.full(1, 1.0))[0, 0], 1.0, atol=1e-5)
    assert np.isclose(cs.sample(np.zeros(1, int), u, v, np.full(1, 1e6))[0, 0], 0.5, atol=0.02)
    assert np.isclose(cs.sample(np.zeros(1, int), u, v, np.full(1, 8.0))[0, 0], 0.5, atol=0.02)


def test_seamless_tile_wraps():
    rng = np.random.default_rng(0)
    tile = rng.integers(0, 255, (64, 64, 3)).astype(np.uint8)
    tile = np.cumsum(tile.astype(float), axis=1)
    tile = (tile / tile.max() * 255).astype(np.uint8)    # strong left-right gradient: a seam
    out = make_seamless(tile).astype(float)
    seam = np.abs(out[:, 0] - out[:, -1]).mean()
    inner = np.abs(np.diff(out, axis=1)).mean()
    assert np.abs(tile[:, 0].astype(float) - tile[:, -1]).mean() > 100
    assert seam < 3 * inner + 1


def test_lightmap_interpolation_is_exact_for_linear_fields():
    V = np.array([[0, 0, 0], [2.0, 0, 0], [0, 1.3, 0], [5, 5, 1]], np.float32)
    F = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
    n = lightmap.resolution(V, F, spacing=0.25)
    pts, nrm = lightmap.sample_points(V, F, n)
    assert len(pts) == lightmap.offsets(n)[-1]
    assert np.allclose(np.abs(nrm[:, 2]).max(), 1.0) and np.allclose(np.linalg.norm(nrm, axis=1), 1)
    field = np.stack([pts[:, 0], 2 * pts[:, 1] - pts[:, 2], np.ones(len(pts))], -1)
    rng = np.random.default_rng(1)
    a, b = rng.random(500), rng.random(500)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    tri = rng.integers(0, 2, 500)
    got = lightmap.lookup(field.astype(np.float32), lightmap.offsets(n), n, tri, np.stack([a, b], -1))
    P = V[F[tri]].astype(float)
    q = P[:, 0] + a[:, None] * (P[:, 1] - P[:, 0]) + b[:, None] * (P[:, 2] - P[:, 0])
    want = np.stack([q[:, 0], 2 * q[:, 1] - q[:, 2], np.ones(500)], -1)
    assert np.allclose(got, want, atol=1e-4)


def test_loop_path_and_speed():
    sq = np.array([[0, 0], [10, 0], [10, 6], [0, 6.0]])
    path = LoopPath(sq, smoothing_m=0.8)
    assert 30.0 < path.length < 32.0                 # rounded corners shorten the 32 m square
    s, v = arc_positions(path, 200, np.random.default_rng(0), max_speed=5.0)
    step = np.diff(s)
    assert np.all(step > 0) and np.isclose(s[-1] + step.mean(), path.length, rtol=0.05)
    assert np.isclose(v, path.length / 20.0)
    # too few frames for the whole loop at 1 m/s: it covers the part driven in 20 s
    s1, v1 = arc_positions(path, 200, np.random.default_rng(0), max_speed=1.0)
    assert np.isclose(v1, 1.0) and np.isclose(s1[-1] - s1[0], 20.0, rtol=0.05)
    s2, _ = arc_positions(path, 50, np.random.default_rng(0), rate_hz=5.0, max_speed=5.0)
    assert np.isclose(s2[-1] + np.diff(s2).mean(), path.length, rtol=0.05)
    _, _, k = path.at(s)
    # slower in the turns
    assert step[np.abs(k[:-1]) > 0.5].mean() < step[np.abs(k[:-1]) < 0.05].mean()


def test_clear_lateral_keeps_away_from_walls():
    path = LoopPath(np.array([[0, 0], [10, 0], [10, 6], [0, 6.0]]), 0.5)
    s = np.linspace(0, path.length, 120, endpoint=False)
    lat = np.full(120, 1.5)
    xy, head, _ = path.at(s)
    # a "wall" 1.2 m outside the loop: distance from points to the rectangle [-1.2, 11.2] x [-1.2, 7.2]
    def dist(p):
        return np.min(np.stack([p[:, 0] + 1.2, 11.2 - p[:, 0], p[:, 1] + 1.2, 7.2 - p[:, 1]]), 0)
    out = clear_lateral(path, s, -lat, 0.5, dist, 0.45)      # negative = right = outside (ccw loop)
    left = np.stack([-np.sin(head), np.cos(head)], -1)
    assert np.all(dist(np.column_stack([xy + left * out[:, None], np.zeros(120)])) >= 0.45 - 1e-9)
    assert np.all(np.abs(out) <= 1.5) and np.abs(out).max() > 0.6
    assert np.allclose(clear_lateral(path, s, lat * 0.5, 0.5, lambda p: np.full(len(p), 9.0), 0.45), 0.75)


def test_mount_and_lidar_pattern():
    T = camera_mount((0.2, 0.0, 0.8))
    assert np.allclose(T.R @ [0, 0, 1], [1, 0, 0])          # optical axis = base forward
    assert np.allclose(T.R @ [0, 1, 0], [0, 0, -1])         # image down = base down
    d = LidarSpec().directions()
    assert d.shape == (16 * 1800, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)


def test_cli_errors(tmp_path, capsys):
    from cloudvision_vps.cli.main import main

    assert main(["world", "generate", "--scenario", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "valid: office, small, office-changed, office-moving, small-moving" in capsys.readouterr().err
    (tmp_path / "y").mkdir()
    (tmp_path / "y" / "f").write_text("x")
    # exit codes of the CLI conventions (e7b5728): an output folder in the way is a runtime
    # failure (1), like a folder that is not a world
    assert main(["world", "generate", "--scenario", "small", "--out", str(tmp_path / "y")]) == 1
    assert "exists and is not empty" in capsys.readouterr().err
    assert main(["world", "preview", str(tmp_path / "y"), "--out", str(tmp_path / "p.png")]) == 1


def test_cli_generate_and_preview(tmp_path):
    from cloudvision_vps.cli.main import main

    out = tmp_path / "w"
    assert main(["world", "generate", "--scenario", "small", "--out", str(out), "--seed", "1",
                 "--scout-frames", "3", "--robot-frames", "3", "--image-scale", "0.15",
                 "--lateral-offset", "0.8", "--heading-offset-deg", "20", "--blur", "1.0"]) == 0
    assert main(["world", "preview", str(out), "--out", str(tmp_path / "p.png"), "--frames", "2"]) == 0
    cv2 = pytest.importorskip("cv2")
    im = cv2.imread(str(tmp_path / "p.png"))
    assert im is not None and im.shape[0] > 300 and im.std() > 10
