"""Real training pairs from posed RGB-D (tools/models/realpairs.py), the cnn_real build and its
CLI options. The data tests read a few frames of ../shared/data/tum-fr1-rpy (skip without it)."""
from __future__ import annotations

import numpy as np
import pytest

from cloudvision_vps.cli.main import main
from cloudvision_vps.models import realpairs
from cloudvision_vps.models.pairs import Pair


@pytest.fixture(scope="module")
def tum(shared_data):
    folder = shared_data / "tum-fr1-rpy"
    if not (folder / "map_frames.txt").is_file():
        pytest.skip(f"{folder}: not there (the TUM protocol folder)")
    return folder


@pytest.fixture(scope="module")
def frames(tum):
    return realpairs.tum_map_frames(tum)


def test_only_map_frames_and_never_a_query(tum, frames):
    map_stems = {line.split()[0] for line in (tum / "map_frames.txt").read_text().splitlines()
                 if line.strip()}
    assert len(frames) == len(map_stems) == 346
    query_stamps = np.loadtxt(tum / "queries_gt.txt", usecols=0, comments="#")
    stamps = np.array([f.timestamp for f in frames.frames])
    assert len(query_stamps) == 116
    assert np.abs(stamps[:, None] - query_stamps[None]).min() > 0.01
    assert stamps.max() < query_stamps.min()          # the map is the first half in time
    stamps = [f.timestamp for f in frames.frames]
    assert stamps == sorted(stamps)
    assert frames.camera.model == "FULL_OPENCV"


def test_a_query_among_the_map_frames_is_refused(tum, frames, tmp_path):
    for name in ("rgb", "depth", "rgb.txt", "depth.txt", "groundtruth.txt", "map_frames.txt",
                 "associations.txt"):
        (tmp_path / name).symlink_to(tum / name)
    first = (tum / "map_frames.txt").read_text().split()[0]
    for name in (first, f"rgb/{first}.jpg", f"{first}.jpg"):
        (tmp_path / "queries_gt.txt").write_text(f"# name pose\n{name} 0 0 0 0 0 0 1\n")
        with pytest.raises(ValueError, match="are queries"):
            realpairs.tum_map_frames(tmp_path)


@pytest.fixture(scope="module")
def pair_and_reverse(frames):
    conf = realpairs.RealPairConfig(crop_hw=(480, 640), crop_jitter_px=0.0, scales=(1.0,),
                                    scale_ratio=(1.0, 1.0))
    rng = np.random.default_rng(0)
    pairs = (realpairs.crop_pair(frames, 100, 110, rng, conf),
             realpairs.crop_pair(frames, 110, 100, rng, conf))
    assert pairs[0] is not None and pairs[1] is not None
    return pairs


def test_correspondences_agree_with_depth_and_poses_both_ways(pair_and_reverse):
    """A -> B -> A (each direction from its own depth and its own refined pose) comes back to
    the start pixel."""
    ab, ba = pair_and_reverse
    assert ab.valid.mean() > 0.3 and ba.valid.mean() > 0.3
    loop = ab.T_a_b @ ba.T_a_b
    assert np.linalg.norm(loop.t) < 0.01 and np.degrees(np.linalg.norm(loop.log()[3:])) < 0.5
    v, u = np.nonzero(ab.valid)
    uv_b = ab.uv_b[v, u]
    j, i = np.round(uv_b[:, 0]).astype(int), np.round(uv_b[:, 1]).astype(int)
    back_ok = ba.valid[i, j]
    assert back_ok.mean() > 0.8
    back = ba.uv_b[i, j][back_ok]
    err = np.linalg.norm(back - np.stack([u, v], -1)[back_ok], axis=1)
    assert np.median(err) < 1.0          # rounding to B's pixel grid: <= 0.7 px plus depth noise
    assert np.quantile(err, 0.9) < 3.0


def test_true_correspondences_match_the_images_better_than_shifted_ones(pair_and_reverse):
    for p in pair_and_reverse:
        err = realpairs.photometric_error(p)
        for shift in ([4, 0], [0, 4]):
            moved = Pair(p.rgb_a, p.rgb_b, p.uv_b + np.float32(shift), p.valid, p.T_a_b)
            assert err < realpairs.photometric_error(moved)


def _orb_error(p: Pair) -> float:
    """Median distance (px) between B's ORB keypoints and where the pair puts their A matches:
    a detector the refinement (SIFT) does not use."""
    import cv2

    orb = cv2.ORB_create(3000)
    ka, da = orb.detectAndCompute(cv2.cvtColor(p.rgb_a, cv2.COLOR_RGB2GRAY), None)
    kb, db = orb.detectAndCompute(cv2.cvtColor(p.rgb_b, cv2.COLOR_RGB2GRAY), None)
    err = []
    for m in cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(da, db, k=2):
        if len(m) == 2 and m[0].distance < 0.75 * m[1].distance:
            u, v = np.round(ka[m[0].queryIdx].pt).astype(int)
            if p.valid[v, u]:
                err.append(np.linalg.norm(p.uv_b[v, u] - np.array(kb[m[0].trainIdx].pt)))
    assert len(err) > 100
    return float(np.median(err))


def test_refined_poses_put_correspondences_closer_to_keypoint_matches(frames):
    """The ground truth alone is 2-5 px off (its time stamps); the SIFT refinement brings an
    independent detector's matches to ~1-2 px (ORB's own noise is ~1 px)."""
    errs = {}
    for refine in (False, True):
        conf = realpairs.RealPairConfig(crop_hw=(480, 640), crop_jitter_px=0.0, refine=refine,
                                        scales=(1.0,), scale_ratio=(1.0, 1.0))
        p = realpairs.crop_pair(frames, 280, 290, np.random.default_rng(0), conf)
        errs[refine] = _orb_error(p)
    assert errs[True] < 2.0 and errs[True] < 0.8 * errs[False], errs


def test_cropped_pairs_are_deterministic_and_inside_both_windows(frames):
    conf = realpairs.RealPairConfig(gap=(3, 10))
    a = realpairs.real_pairs(frames, 3, seed=5, conf=conf, frame_range=(0, 30))
    b = realpairs.real_pairs(frames, 3, seed=5, conf=conf, frame_range=(0, 30))
    assert len(a) == 3
    for p, q in zip(a, b):
        assert p.rgb_a.shape == p.rgb_b.shape == (*conf.crop_hw, 3)
        np.testing.assert_array_equal(p.uv_b, q.uv_b)
        np.testing.assert_array_equal(p.rgb_a, q.rgb_a)
        assert p.valid.mean() >= conf.min_valid
        uv = p.uv_b[p.valid]
        assert uv.min() >= 0 and uv[:, 0].max() <= conf.crop_hw[1] - 1
        assert uv[:, 1].max() <= conf.crop_hw[0] - 1


def test_tiny_real_fine_tune_exports_cnn_real(tum, tmp_path):
    from cloudvision_vps.models.build import build_cnn_real
    from cloudvision_vps.models.export import onnx_session, run_onnx
    from cloudvision_vps.models.train import RealTuneConfig, TrainConfig
    from cloudvision_vps.server.engine import registry

    conf = RealTuneConfig(real_pairs=4, synthetic_pairs=0,
                          train=TrainConfig(steps=2, batch=2, samples=32, log_every=1))
    paths = [build_cnn_real(tmp_path / str(k), 0, tum, conf=conf) for k in range(2)]
    info = registry.read_model_info(paths[0])
    assert paths[0].name == registry.MODELS["dense_features"]["cnn_real"]
    assert info["name"] == "cnn_real" and info["seed"] == 0
    assert info["init_sha256"] == registry.read_model_info(paths[1])["init_sha256"]
    image = np.random.default_rng(0).random((1, 3, 96, 128), dtype=np.float32)
    a, b = (run_onnx(onnx_session(p), image) for p in paths)
    shipped = run_onnx(onnx_session(registry.get_model_path("dense_features", "cnn")), image)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])       # deterministic for a seed
    assert not np.allclose(a["features_0"], shipped["features_0"], atol=1e-6)  # it trained


def test_build_real_options_are_checked(tmp_path, capsys):
    assert main(["models", "build", "--out", str(tmp_path), "--only-real"]) == 2
    assert "--real-tum" in capsys.readouterr().err
    missing = tmp_path / "nope"
    assert main(["models", "build", "--out", str(tmp_path), "--only-real",
                 "--real-tum", str(missing)]) == 2
    assert "nope" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.onnx"))


def test_build_real_names_a_folder_without_the_protocol(tmp_path, capsys):
    assert main(["models", "build", "--out", str(tmp_path), "--only-real",
                 "--real-tum", str(tmp_path)]) == 2
    assert "map_frames.txt" in capsys.readouterr().err


def test_feature_metrics_on_held_out_real_pairs(tum, capsys):
    assert main(["models", "feature-metrics", "--tum", str(tum), "--pairs", "2",
                 "--model", "filterbank", "--json"]) == 0
    import json

    out = json.loads(capsys.readouterr().out)
    assert out[0]["name"] == "filterbank" and len(out[0]["levels"]) == 3


def test_resized_pairs_keep_their_correspondences(frames):
    """A at 0.75 (the engine's dense size) and B at 0.75 x 1.1: still photometrically right."""
    conf = realpairs.RealPairConfig(crop_hw=(300, 400), crop_jitter_px=0.0, scales=(0.75,),
                                    scale_ratio=(1.1, 1.1))
    p = realpairs.crop_pair(frames, 100, 106, np.random.default_rng(0), conf)
    assert p is not None and p.valid.mean() > 0.3
    err = realpairs.photometric_error(p)
    for shift in ([3, 0], [0, 3], [-3, 0], [0, -3]):
        moved = Pair(p.rgb_a, p.rgb_b, p.uv_b + np.float32(shift), p.valid, p.T_a_b)
        assert err < realpairs.photometric_error(moved)


def test_motion_blur_is_a_normalised_line_and_off_by_default():
    import torch

    from cloudvision_vps.models.train import TrainConfig, _motion_blur, augment

    x = torch.zeros(1, 1, 21, 21)
    x[0, 0, 10, 10] = 1.0
    y = _motion_blur(x, 9.0, 0.0)[0, 0]
    assert abs(float(y.sum()) - 1.0) < 1e-6
    rows, cols = torch.nonzero(y > 0).T
    assert set(rows.tolist()) == {10} and cols.min() == 6 and cols.max() == 14
    vertical = torch.nonzero(_motion_blur(x, 9.0, np.pi / 2)[0, 0] > 1e-6).T
    assert set(vertical[1].tolist()) == {10}
    # without motion_blur, augment draws exactly what it drew before (the synthetic recipe)
    rgb = np.random.default_rng(0).integers(0, 255, (16, 16, 3), dtype=np.uint8)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(augment(rgb, TrainConfig(), g1), augment(rgb, TrainConfig(), g2, None))
    assert torch.equal(torch.rand(3, generator=g1), torch.rand(3, generator=g2))
