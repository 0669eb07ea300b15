"""EngineConfig: sections, flat keys (the accepted input form), presets, unknown keys."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest

from cloudvision_vps.server.engine.config import (FLAT, PRESET_KEYS, PRESETS, SECTIONS, Alignment,
                                                  EngineConfig, flat_keys)
from cloudvision_vps.server.engine.factory import build_stages
from cloudvision_vps.server.engine.pipeline import FIXED_KEYS, Localizer


def test_every_default_is_defined_once_in_its_section():
    c = EngineConfig()
    assert c == EngineConfig(preset="default") == EngineConfig.from_dict({}) == EngineConfig.from_dict(None)
    for key, (section, field) in FLAT.items():
        default = next(f.default for f in dataclasses.fields(SECTIONS[section]) if f.name == field)
        assert c.to_dict()[key] == default == getattr(getattr(c, section), field)
    # the values the engine ran with before the sections (a few, by their flat names)
    assert (c.num_references, c.max_hypotheses, c.pnp_pool_size, c.pnp_spread_max, c.deep_references,
            c.anchor_weight, c.max_points, c.to_dict()["keypoints"]) == (15, 8, 8, 8, 60, 0.1, 1024, "sift")


def test_the_config_is_the_choices_a_user_makes_and_the_rest_are_the_same_constants():
    """20 keys (issue #14); the 22 that became constants keep their former defaults, and a
    stage built from the config runs with them."""
    from cloudvision_vps.server.engine import hypotheses, ingest, lm, pipeline, verify

    assert len(FLAT) == 20
    st = build_stages(EngineConfig())
    assert st.lm_options == lm.LMOptions(loss="barron0", loss_scale=0.1, max_iterations=30)
    v = st.verifier
    assert (v.inlier_threshold, v.min_support, v.sparse_fraction, v.sparse_min_inliers,
            v.sparse_accept, v.sparse_min_support) == (0.5, 0.3, 0.3, 8, 20, 0.2)
    assert st.initializer.pnp_method == "poselib"
    assert (pipeline.SETTLE_SUPPORT, pipeline.SETTLE_INLIERS, pipeline.ALIGN_REFERENCES,
            pipeline.PRIOR_RADIUS_M, pipeline.PRIOR_ANGLE_DEG, pipeline.SEED) == (0.5, 40, 3, 5.0, 60.0, 0)
    assert (hypotheses.POOL_RADIUS_M, hypotheses.SPREAD_ANGLE_DEG) == (1.5, 60.0)
    # the deep PnP's places: 12 by default, 20 in wide_baseline, as the former deep_places
    assert EngineConfig().deep_references // hypotheses.DEEP_RANKS_PER_PLACE == 12
    assert EngineConfig(preset="wide_baseline").deep_references // hypotheses.DEEP_RANKS_PER_PLACE == 20
    assert ingest.RECORDED == {"max_points_per_image": 3000, "ivf_nlist": 64, "pq_m": 16, "seed": 0,
                               "fuse_ray_deg": 20.0, "fuse_scale": 1.5}
    for gone in ("loss", "loss_scale", "lm_max_iterations", "levels", "seed", "inlier_threshold",
                 "min_support", "sparse_fraction", "sparse_min_inliers", "sparse_accept",
                 "sparse_min_support", "early_accept_support", "early_accept_inliers",
                 "align_references", "prior_max_distance_m", "prior_max_angle_deg", "ivf_nlist",
                 "pq_m", "max_points_per_image", "pnp_method", "pnp_pool_m", "deep_places"):
        assert gone not in FLAT
        with pytest.raises(ValueError, match=rf"unknown engine option\(s\) \['{gone}'\]; valid: .*min_confidence"):
            EngineConfig.from_dict({gone: 1})
    assert verify.MIN_SUPPORT == 0.3


def test_sections_and_flat_keys_are_the_same_config():
    a = EngineConfig(anchor_weight=0.2, keypoints="orb", num_references=4)
    b = EngineConfig.from_dict({"alignment": {"anchor_weight": 0.2}, "keypoints": {"detector": "orb"},
                                "retrieval": {"num_references": 4}})
    c = EngineConfig(alignment=Alignment(anchor_weight=0.2), keypoints="orb", num_references=4)
    assert a == b == c and a.alignment.anchor_weight == 0.2 == a.anchor_weight
    assert a.keypoints.detector == "orb" and a.to_dict()["keypoints"] == "orb"
    # a flat key beside its section is the more specific: it wins
    assert EngineConfig(alignment={"anchor_weight": 0.2}, anchor_weight=0.3).anchor_weight == 0.3
    # round trips: flat dict and nested sections
    for cfg in (a, EngineConfig(preset="fast", min_confidence=0.9)):
        assert EngineConfig.from_dict(cfg.to_dict()) == cfg
        assert EngineConfig.from_dict(cfg.sections()) == cfg
    assert a.replace(alignment={"max_points": 7}).max_points == 7
    assert a.replace(alignment={"max_points": 7}).anchor_weight == 0.2


def test_unknown_keys_and_bad_values_are_refused_with_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown engine option\(s\) \['lm_iterations'\]; valid: .*anchor_weight"):
        EngineConfig.from_dict({"lm_iterations": 3})
    with pytest.raises(ValueError, match=r"\['anchor_weigth'\] in section 'alignment'; valid: .*anchor_weight"):
        EngineConfig.from_dict({"alignment": {"anchor_weigth": 3}})
    with pytest.raises(ValueError, match="is a section"):
        EngineConfig.from_dict({"alignment": 3})
    with pytest.raises(ValueError, match=r"unknown engine preset 'fastest'; valid: \['default', 'fast', 'wide_baseline'\]"):
        EngineConfig.from_dict({"preset": "fastest"})
    with pytest.raises(ValueError, match="unknown engine preset"):
        EngineConfig().replace(preset="fastest")
    with pytest.raises(ValueError, match="EngineConfig.anchor_weight must be >= 0"):
        EngineConfig(alignment={"anchor_weight": -0.5})
    with pytest.raises(ValueError, match="EngineConfig.keypoints"):
        EngineConfig(keypoints="akaze")
    # knobs that became constants are unknown keys now
    for gone in ("spread_check", "pnp_agree_m", "lm_lambda", "levels_from_pnp", "min_hypotheses"):
        with pytest.raises(ValueError, match="unknown engine option"):
            EngineConfig.from_dict({gone: 1})
    with pytest.raises(dataclasses.FrozenInstanceError):
        EngineConfig().preset = "fast"


def test_presets_set_query_time_keys_only_and_default_is_the_defaults():
    assert PRESETS["default"] == {}
    assert not set(PRESET_KEYS) & set(FIXED_KEYS)      # a request may name any preset
    fast, wide = EngineConfig(preset="fast"), EngineConfig.from_dict({"preset": "wide_baseline"})
    assert fast.preset == "fast" and fast.num_references == 5 and fast.pnp_spread_max == 0
    assert fast.pnp_pool_size == 1 and fast.deep_references == 0 and fast.max_hypotheses == 4
    assert wide.max_hypotheses > EngineConfig().max_hypotheses and wide.pnp_spread_max > 8
    for name, keys in PRESETS.items():
        cfg = EngineConfig(preset=name)
        assert {k: cfg.to_dict()[k] for k in keys} == keys
        assert {k: v for k, v in cfg.to_dict().items() if k not in PRESET_KEYS and k != "preset"} \
            == {k: v for k, v in EngineConfig().to_dict().items() if k not in PRESET_KEYS and k != "preset"}
    # explicit keys win over the preset
    assert EngineConfig(preset="fast", num_references=9).num_references == 9
    st = build_stages(fast)
    assert st.retrieval.num_references == 5 and st.hypotheses.pnp_spread_max == 0


def test_a_preset_over_a_server_config_resets_its_keys_and_keeps_the_rest():
    server = EngineConfig(preset="fast", min_confidence=0.9, max_points=500)
    back = server.replace(preset="default")
    assert back.preset == "default" and back.num_references == 15 and back.deep_references == 60
    assert back.min_confidence == 0.9 and back.max_points == 500
    wide = server.replace(preset="wide_baseline", max_hypotheses=3)
    assert wide.num_references == 20 and wide.max_hypotheses == 3 and wide.min_confidence == 0.9


def test_per_request_options_take_a_preset_and_refuse_fixed_keys_in_any_form():
    loc = SimpleNamespace(config=EngineConfig(min_confidence=0.8), stages="the server's")
    stages = lambda options: Localizer._stages(loc, options)  # noqa: E731
    assert stages(None) == "the server's"
    st = stages({"preset": "fast"})
    assert st.retrieval.num_references == 5 and st.verifier.min_confidence == 0.8
    st = stages({"preset": "wide_baseline", "verification": {"min_confidence": 0.5}})
    assert st.hypotheses.max_hypotheses == 12 and st.verifier.min_confidence == 0.5
    for bad in ({"dense_max_side": 100}, {"models": {"dense_max_side": 100}},
                {"keypoints": "orb"}, {"keypoints": {"num_keypoints": 10}}):
        with pytest.raises(ValueError, match="fixed when the engine/map is built"):
            stages(bad)
    with pytest.raises(ValueError, match="valid"):
        stages({"nope": 1})
    assert flat_keys({"preset": "fast", "alignment": {"max_points": 3}, "anchor_weight": 0}) == \
        {"max_points": 3, "anchor_weight": 0}


def test_the_api_offers_the_engine_presets():
    import typing

    from cloudvision_vps.server.api.schemas import LocalizeOptions

    literal = next(a for a in typing.get_args(LocalizeOptions.model_fields["preset"].annotation)
                   if typing.get_origin(a) is typing.Literal)
    assert list(typing.get_args(literal)) == list(PRESETS)
