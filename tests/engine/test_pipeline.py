"""End to end on the synthetic room: ingest, save/load, localize, prior, not_localized."""
from __future__ import annotations

import copy
import hashlib

import numpy as np
import pytest

from cloudvision_vps.geometry import Camera, pose_errors
from cloudvision_vps.server.engine import EngineConfig, Localizer, PreparedMap, Prior, ingest
from cloudvision_vps.server.engine.prepared import MAP_ONLY, MUST_MATCH

from synthetic import RoomScene, make_map, orbit_poses, perturb

CAM = Camera.pinhole(240, 180, 180.0, 180.0, 119.5, 89.5)
STAGES = {"retrieve", "extract", "init", "select", "align", "verify", "total"}


def _shipped_global():
    try:
        from cloudvision_vps.server.engine.registry import get_model_path

        return get_model_path("global_descriptor")
    except Exception:  # registry or file missing in this checkout
        return None


@pytest.fixture(scope="module")
def world(tiny_models):
    """Tiny dense model; the shipped retrieval model when present (the tiny colour-layout
    descriptor only retrieves for small viewpoint changes)."""
    scene = RoomScene(3)
    db = orbit_poses(10)
    m = make_map(scene, CAM, db, spacing=0.04)
    glob = _shipped_global() or tiny_models[1]
    cfg = EngineConfig(dense_features=str(tiny_models[0]), global_descriptor=str(glob),
                       num_threads=1, num_references=2)
    loc = Localizer.from_config(cfg)
    seen = []
    pm = loc.prepare_map(m, progress=lambda i, n: seen.append((i, n)))
    assert seen[-1] == (10, 10)
    return scene, db, loc, pm


def _queries(scene, db, n, dt, dr, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        T = perturb(db[(3 * k) % len(db)], dt, dr, rng)
        out.append((T, scene.render(CAM, T)[0]))
    return out


def test_localizes_off_the_database_views(world):
    """Retrieval -> PnP -> LM, 30 cm / 20 deg away from the database views."""
    if _shipped_global() is None:
        pytest.skip("shipped global descriptor model not built (cloudvision models build)")
    scene, db, loc, pm = world
    errs = []
    for T_true, img in _queries(scene, db, 4, 0.3, 20.0):
        res = loc.localize(pm, img, CAM)
        assert res.status == "localized", res.message
        errs.append(pose_errors(res.T_map_cam, T_true))
        assert set(res.timings_ms) >= STAGES
        assert res.covariance.shape == (6, 6)
        assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
        assert 0.0 <= res.confidence <= 1.0 and res.num_points >= 10
        assert res.references and all(r in pm.names for r in res.references)
    et, er = np.array(errs).T
    assert np.median(et) < 0.01 and np.median(er) < 0.3, errs


def test_sparse_init_widens_the_basin(world):
    """30 cm / 25 deg from the nearest database view (references from a coarse prior): the
    PnP initialisation gets there, dense LM from the reference alone does not."""
    scene, db, loc, pm = world
    rng = np.random.default_rng(5)
    ok_pnp = ok_dense = 0
    for k in range(3):
        T_true = perturb(db[3 * k], 0.3, 25.0, rng)
        img = scene.render(CAM, T_true)[0]
        prior = Prior(db[3 * k], 0.5, 30.0)
        a = loc.localize(pm, img, CAM, prior=prior, options={"use_sparse_init": True})
        b = loc.localize(pm, img, CAM, prior=prior, options={"use_sparse_init": False})
        ea, eb = pose_errors(a.T_map_cam, T_true), pose_errors(b.T_map_cam, T_true)
        ok_pnp += a.localized and ea[0] < 0.01 and ea[1] < 0.3
        ok_dense += b.localized and eb[0] < 0.01 and eb[1] < 0.3
        assert not (b.localized and eb[0] > 0.1), "a wrong pose must not be reported"
    assert ok_pnp == 3 and ok_dense < 3


def test_dense_only_from_reference_needs_small_offset(world):
    """Without the sparse initialisation, LM from the reference pose handles small offsets."""
    scene, db, loc, pm = world
    for T_true, img in _queries(scene, db, 2, 0.04, 2.0, seed=1):
        res = loc.localize(pm, img, CAM, options={"use_sparse_init": False})
        assert res.localized, res.message
        assert res.details["hypotheses"][0].startswith("reference:")
        dt, dr = pose_errors(res.T_map_cam, T_true)
        assert dt < 0.02 and dr < 0.5


def test_min_confidence_per_request_trades_recall_for_safety(world):
    """The calibrated confidence is reported either way; a request asking for more than it
    gets not_localized (and no pose), one asking for less gets the pose."""
    scene, db, loc, pm = world
    (T_true, img), = _queries(scene, db, 1, 0.04, 2.0, seed=1)
    res = loc.localize(pm, img, CAM, options={"use_sparse_init": False})
    assert res.localized and 0.0 < res.confidence <= 1.0
    assert set(res.details["verdict_features"]) >= {"support", "log_inliers", "margin"}
    strict = loc.localize(pm, img, CAM, options={"use_sparse_init": False,
                                                 "min_confidence": min(res.confidence + 1e-6, 1.0)})
    assert not strict.localized and strict.T_map_cam is None and "confidence" in strict.message
    assert strict.confidence == pytest.approx(res.confidence)
    with pytest.raises(ValueError, match="min_confidence"):
        loc.localize(pm, img, CAM, options={"min_confidence": 1.5})


def test_a_request_names_a_preset(world):
    """options={"preset": ...} per query: the same pose as the default on an easy query,
    the fast preset's caps honoured; a preset the engine does not know is refused."""
    scene, db, loc, pm = world
    (T_true, img), = _queries(scene, db, 1, 0.04, 2.0, seed=1)
    opts = {"use_sparse_init": False}
    base = loc.localize(pm, img, CAM, options=opts)
    for preset in ("default", "fast", "wide_baseline"):
        res = loc.localize(pm, img, CAM, options={**opts, "preset": preset})
        assert res.localized, (preset, res.message)
        assert pose_errors(res.T_map_cam, T_true)[0] < 0.02
    fast = loc.localize(pm, img, CAM, options={**opts, "preset": "fast"})
    assert len(fast.details["hypotheses"]) <= 4
    with pytest.raises(ValueError, match="unknown engine preset"):
        loc.localize(pm, img, CAM, options={"preset": "fastest"})
    assert base.localized


def test_prior_skips_retrieval(world):
    scene, db, loc, pm = world
    (T_true, img), = _queries(scene, db, 1, 0.05, 3.0, seed=2)
    res = loc.localize(pm, img, CAM, prior=Prior(T_true, 0.1, 5.0),
                       options={"use_sparse_init": False})
    assert res.localized and res.details["hypotheses"][0] == "prior"
    assert pose_errors(res.T_map_cam, T_true)[0] < 0.01


def test_unrelated_image_is_not_localized(world):
    _, _, loc, pm = world
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, (CAM.height, CAM.width, 3), dtype=np.uint8)
    for img in (noise, np.full_like(noise, 128)):
        res = loc.localize(pm, img, CAM)
        assert res.status == "not_localized" and res.T_map_cam is None, res.message
        assert res.message


def test_save_load_roundtrip(world, tmp_path):
    scene, db, loc, pm = world
    pm.save(tmp_path / "prep")
    with pytest.raises(FileExistsError):
        pm.save(tmp_path / "prep")
    pm2 = PreparedMap.load(tmp_path / "prep")
    assert pm2.names == pm.names and isinstance(pm2.ref_features[0], np.memmap)
    (T_true, img), = _queries(scene, db, 1, 0.1, 5.0, seed=3)
    a, b = loc.localize(pm, img, CAM), loc.localize(pm2, img, CAM)
    assert a.localized and b.localized
    assert a.T_map_cam.distance(b.T_map_cam)[0] < 1e-6
    with pytest.raises(FileNotFoundError, match="prepared"):
        PreparedMap.load(tmp_path)


def test_input_and_config_errors(world):
    _, _, loc, pm = world
    with pytest.raises(ValueError, match="camera"):
        loc.localize(pm, np.zeros((10, 10, 3), np.uint8), CAM)
    with pytest.raises(ValueError, match="uint8"):
        loc.localize(pm, np.zeros((CAM.height, CAM.width, 3), np.float32), CAM)
    with pytest.raises(ValueError, match="valid"):
        loc.localize(pm, np.zeros((CAM.height, CAM.width, 3), np.uint8), CAM, options={"nope": 1})
    with pytest.raises(ValueError, match="fixed"):
        loc.localize(pm, np.zeros((CAM.height, CAM.width, 3), np.uint8), CAM,
                     options={"dense_features": "x"})
    with pytest.raises(ValueError, match="unknown engine option"):
        EngineConfig.from_dict({"lm_iterations": 3})
    with pytest.raises(ValueError, match="loss"):
        EngineConfig(loss="l3")
    assert EngineConfig.from_dict({"max_points": 5}).max_points == 5


def test_prepared_map_must_match_the_engine(world):
    _, _, loc, pm = world
    other = Localizer.from_config(loc.config.replace(dense_max_side=120))
    img = np.zeros((CAM.height, CAM.width, 3), np.uint8)
    with pytest.raises(ValueError, match="dense_max_side"):
        other.localize(pm, img, CAM)
    with pytest.raises(ValueError, match="dense_max_side"):
        other.check_compatible(pm)
    loc.check_compatible(pm)


def test_ingest_records_every_setting(world):
    _, _, loc, pm = world
    # and the map's pose noise (a property of the map's data, not a setting; none here)
    assert set(pm.info) == set(MUST_MATCH) | set(MAP_ONLY) | {"pose_noise"}
    assert pm.info["pose_noise"] is None
    assert pm.info["dense_features_sha256"] == hashlib.sha256(loc.dense.path.read_bytes()).hexdigest()
    assert pm.info["global_descriptor_sha256"] == hashlib.sha256(
        loc.global_net.path.read_bytes()).hexdigest()
    for key in MAP_ONLY:  # an engine key's value, or the ingest constant's (issue #14)
        assert pm.info[key] == (ingest.RECORDED[key] if key in ingest.RECORDED
                                else getattr(loc.config, key)), key


def test_a_map_recorded_with_the_former_ingest_keys_still_loads_and_is_used(world, tmp_path):
    """Maps prepared before 2026-12-17 recorded max_points_per_image, ivf_nlist, pq_m and
    seed as engine keys: the same names and values as now, and never compared."""
    scene, db, loc, pm = world
    old = copy.copy(pm)
    old.info = {**pm.info, "max_points_per_image": 2000, "ivf_nlist": 32, "pq_m": 8, "seed": 3}
    loaded = PreparedMap.load(old.save(tmp_path / "old"))
    loc.check_compatible(loaded)
    (T_true, img), = _queries(scene, db, 1, 0.04, 2.0, seed=1)
    assert loc.localize(loaded, img, CAM).localized


@pytest.mark.parametrize("key", MUST_MATCH)
def test_each_recorded_model_and_input_setting_is_compared(world, key):
    """A map whose recorded value differs in any one MUST_MATCH key is refused, naming it."""
    _, _, loc, pm = world
    changed = copy.copy(pm)
    value = pm.info[key]
    changed.info = {**pm.info, key: (value + 1 if isinstance(value, int) else f"{value}-other")}
    with pytest.raises(ValueError, match=f"{key} "):
        loc.check_compatible(changed)
    old = copy.copy(pm)  # a map prepared before the key was recorded is not refused for it
    old.info = {k: v for k, v in pm.info.items() if k != key}
    loc.check_compatible(old)


@pytest.mark.parametrize("key", MAP_ONLY)
def test_map_only_settings_are_not_compared(world, key):
    """They shape the map side only (the query reads them from the map): another value on
    the server does not make the map unusable."""
    _, _, loc, pm = world
    changed = copy.copy(pm)
    value = pm.info[key]
    changed.info = {**pm.info, key: (value + 1 if isinstance(value, int) else f"{value}-other")}
    loc.check_compatible(changed)


@pytest.mark.parametrize("change", [{"retrieval_max_side": 96}, {"keypoint_max_side": 200},
                                    {"keypoints": "orb"}])
def test_engine_with_other_input_settings_refuses_the_map(world, change):
    _, _, loc, pm = world
    other = Localizer.from_config(loc.config.replace(**change))
    (key,) = change
    with pytest.raises(ValueError, match=f"{key} "):
        other.check_compatible(pm)


def test_engine_with_another_model_refuses_the_map(world, tiny_models, tmp_path):
    """Another retrieval model (the issue's stale FAISS index), and a model file that keeps
    its name but changed (only the SHA-256 tells)."""
    _, _, loc, pm = world
    if str(loc.global_net.path) != str(tiny_models[1]):
        other = Localizer.from_config(loc.config.replace(global_descriptor=str(tiny_models[1])))
        with pytest.raises(ValueError, match="global_descriptor"):
            other.check_compatible(pm)
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(loc.dense.path))
    model.doc_string = "retrained"  # same name, same graph, another file
    renamed = tmp_path / loc.dense.path.name
    onnx.save(model, str(renamed))
    other = Localizer.from_config(loc.config.replace(dense_features=str(renamed)))
    with pytest.raises(ValueError, match="dense_features_sha256"):
        other.check_compatible(pm)


def test_service_engine_refuses_a_map_prepared_for_another_engine(world, tmp_path):
    """RealEngine.load_prepared raises (-> the map is reported unhealthy, not a 500 per query)."""
    from cloudvision_vps.server.services.engine import RealEngine

    _, _, loc, pm = world
    pm.save(tmp_path / "prepared")
    same = RealEngine(loc.config.to_dict())
    assert same.load_prepared(tmp_path / "prepared").num_images == pm.num_images
    other = RealEngine(loc.config.replace(dense_max_side=120).to_dict())
    with pytest.raises(ValueError, match="upload the map again"):
        other.load_prepared(tmp_path / "prepared")


def test_deadline_stops_the_search(world):
    """``deadline_ms``: no alignment starts once the query has run that long; with no
    attempt at all the answer is not_localized and says why. A budget the query never
    reaches changes nothing."""
    scene, db, loc, pm = world
    (T_true, img), = _queries(scene, db, 1, 0.04, 2.0, seed=3)
    base = loc.localize(pm, img, CAM)
    roomy = loc.localize(pm, img, CAM, options={"deadline_ms": 600_000})
    assert roomy.localized == base.localized and not roomy.details["deadline_reached"]
    assert np.allclose(roomy.T_map_cam.matrix(), base.T_map_cam.matrix())
    late = loc.localize(pm, img, CAM, options={"deadline_ms": 1e-6})
    assert not late.localized and late.details["deadline_reached"]
    assert "deadline" in late.message
    with pytest.raises(ValueError, match="deadline_ms"):
        loc.localize(pm, img, CAM, options={"deadline_ms": 0})


def test_a_settled_search_aligns_only_the_starts_that_could_compete(world, monkeypatch):
    """Once a start settled the search, a further one (a rival, the second start) is aligned
    only if its pre-score reaches ``SETTLED_PRESCORE`` x the best support; the others are
    listed in ``details["skipped"]`` and the pose does not change. The extra start here is
    the true pose 60 cm / 10 deg off, offered after the PnP sources."""
    from cloudvision_vps.server.engine import hypotheses, pipeline, verify

    scene, db, loc, pm = world
    (T_true, img), = _queries(scene, db, 1, 0.04, 2.0, seed=3)
    T_far = perturb(T_true, 0.6, 10.0, np.random.default_rng(1))

    class Far(hypotheses.Source):
        def wanted(self, search):
            return True

        def batches(self):
            yield [hypotheses.Start("pnp", T_far.inverse(), "far", inliers=99)]

    sources = hypotheses.sources
    monkeypatch.setattr(hypotheses, "sources", lambda *a, **k: sources(*a, **k) + [Far()])
    res = loc.localize(pm, img, CAM)
    assert res.localized and res.details["skipped"] == ["pnp:far:99:0"]
    assert "pnp:far:99:0" not in res.details["hypotheses"]
    share = pipeline.SETTLED_PRESCORE
    monkeypatch.setattr(pipeline, "SETTLED_PRESCORE", 0.0)  # every start aligned
    every = loc.localize(pm, img, CAM)
    assert every.details["skipped"] == [] and every.details["hypotheses"][-1] == "pnp:far:99:0"
    assert np.allclose(every.T_map_cam.matrix(), res.T_map_cam.matrix())
    assert every.details["supports"][-1] < share * res.details["support"]  # it could not compete
