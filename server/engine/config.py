"""Engine configuration: the 20 choices a user makes, in six small frozen sections, with named
presets; every default defined once.

``EngineConfig(preset="default", **keys)`` / ``EngineConfig.from_dict(mapping)``: ``keys`` are
the flat option names (``"max_points": 512``, the form of server configs, localize
``options`` and ``cloudvision eval --engine-option``) or whole sections
(``"alignment": {"max_points": 512}``); ``"preset"`` names one of ``PRESETS``. The values are
the sections' defaults, then the preset's, then the keys given. Unknown keys raise
ValueError listing the valid ones. Read a value as ``config.alignment.max_points`` (or, for
the flat name, ``config.max_points``). The stage classes never see this object:
``factory.build_stages`` unpacks it into plain arguments.

A key is a choice a user makes: the models and their input sizes, the threads, the index for
large maps, the keypoint detector and its count, how many references and alignments, the
time budget, each optional source of starts and the keypoint anchors (each with the value
that switches it off), and the safety threshold. What no user would choose is a constant
with a comment beside the code that uses it (issue #14; 22 keys became constants on
2026-12-17, their values unchanged): the stop rule's support and inliers
(``pipeline.SETTLE_SUPPORT``, ``pipeline.SETTLE_INLIERS``), the references aligned and the
prior's search radius (``pipeline.ALIGN_REFERENCES``, ``PRIOR_RADIUS_M``,
``PRIOR_ANGLE_DEG``), the point sampling seed (``pipeline.SEED``); the robust loss, its scale
and the iterations (``lm.LMOptions``); the verdict's thresholds (``verify.INLIER_THRESHOLD``,
``MIN_SUPPORT``, ``SPARSE_*``); the pool's radius and the deep places
(``hypotheses.POOL_RADIUS_M``; one place per ``DEEP_RANKS_PER_PLACE`` = 5 deep ranks: the
former ``deep_places`` of the default and of ``wide_baseline``, 12 and 20), the spread's angle
(``hypotheses.SPREAD_ANGLE_DEG``); the PnP solver (``init.SparseInitializer``: PoseLib); the
map-side sampling and the IVF-PQ cells (``ingest.MAX_POINTS_PER_IMAGE``, ``IVF_NLIST``,
``PQ_M``, ``SEED``); the feature levels (all of them). ``pnp_pool_seeds`` stays a key
because the ``wide_baseline`` preset widens it (3 -> 5 places) and no other key says how
many places the pooled PnP visits.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from . import calibration

INDEX_TYPES = ("flat", "ivfpq")
KEYPOINTS = ("orb", "sift")


def _check(section: Any, positive: tuple = (), non_negative: tuple = (),
           choices: dict | None = None) -> None:
    """ValueError naming the flat key (``EngineConfig.<key>``) of the first bad value."""
    for key, valid in (choices or {}).items():
        if getattr(section, key) not in valid:
            raise ValueError(f"EngineConfig.{key}: {getattr(section, key)!r} is not one of {list(valid)}")
    for key in positive:
        if int(getattr(section, key)) < 1:
            raise ValueError(f"EngineConfig.{key} must be >= 1, got {getattr(section, key)!r}")
    for key in non_negative:
        if int(getattr(section, key)) < 0:
            raise ValueError(f"EngineConfig.{key} must be >= 0, got {getattr(section, key)!r}")


@dataclass(frozen=True)
class Models:
    """The networks (registry name or path to an .onnx file) and their runtime; fixed when
    the engine is built (and recorded in a prepared map)."""

    dense_features: str = "default"       # dense feature model (kind "dense_features")
    global_descriptor: str = "default"    # retrieval model (kind "global_descriptor")
    num_threads: int = 2                  # onnxruntime intra-op threads per session (CNN: 27 vs 44 ms on 2 free cores)
    dense_max_side: int | None = 480      # resize images so max(W, H) <= this before the dense net
    retrieval_max_side: int | None = 320  # same for the global descriptor net

    def __post_init__(self) -> None:
        _check(self, positive=("num_threads",))


@dataclass(frozen=True)
class Retrieval:
    """Which database images a query is compared with."""

    num_references: int = 15              # top-k database images per query (PnP candidates, lazily)
    index_type: str = "flat"              # "flat" (exact inner product) or "ivfpq" (large maps); ingest

    def __post_init__(self) -> None:
        _check(self, positive=("num_references",), choices={"index_type": INDEX_TYPES})


@dataclass(frozen=True)
class Keypoints:
    """Sparse keypoints: the PnP starts, the anchors, the keypoint evidence of the verdict."""

    use_sparse_init: bool = True          # keypoints and PnP at all (False: dense alignment from reference poses)
    detector: str = "sift"                # flat key "keypoints": "sift" (robust on smooth texture) or "orb" (fast); ingest
    num_keypoints: int = 1000             # per image; ingest
    keypoint_max_side: int | None = 320   # detect on the image resized to this max side (None: full size); ingest

    def __post_init__(self) -> None:
        if self.detector not in KEYPOINTS:
            raise ValueError(f"EngineConfig.keypoints: {self.detector!r} is not one of {list(KEYPOINTS)}")
        _check(self, positive=("num_keypoints",))


@dataclass(frozen=True)
class Hypotheses:
    """Where the alignment starts (``hypotheses.sources``) and when the search stops."""

    max_hypotheses: int = 8               # alignments per query at most
    deadline_ms: float | None = None      # no new alignment once the query has run this long; the best so far is verified (None: no limit)
    pnp_pool_size: int = 8                # wide baseline: matches of this many images of one place pooled in one PnP (1: off; also the deep PnP) ...
    pnp_pool_seeds: int = 3               # ... at this many distinct retrieved places
    pnp_spread_max: int = 8               # aliasing: PnP against this many map images spread around the retrieved places (0: off)
    deep_references: int = 60             # nothing supported: places among the retrieval ranks down to this pooled too, one per hypotheses.DEEP_RANKS_PER_PLACE ranks (<= num_references: off)

    def __post_init__(self) -> None:
        if self.deadline_ms is not None and not float(self.deadline_ms) > 0:
            raise ValueError(f"EngineConfig.deadline_ms must be > 0 or None, got {self.deadline_ms!r}")
        _check(self, positive=("max_hypotheses", "pnp_pool_size", "pnp_pool_seeds"),
               non_negative=("deep_references", "pnp_spread_max"))


@dataclass(frozen=True)
class Alignment:
    """The points aligned and what joins them in the feature-metric LM."""

    max_points: int = 1024                # points aligned per query (after dedupe)
    anchor_weight: float = 0.1            # keypoint matches consistent with a PnP start join its LM with this weight each (0: off, dense alone)

    def __post_init__(self) -> None:
        _check(self, positive=("max_points",))
        if not float(self.anchor_weight) >= 0:
            raise ValueError(f"EngineConfig.anchor_weight must be >= 0, got {self.anchor_weight!r}")


@dataclass(frozen=True)
class Verification:
    """The verdict (``verify.Verifier``): whether to trust the pose it chose."""

    min_confidence: float = calibration.MIN_CONFIDENCE  # P(within 25 cm, 5 deg) below this: not_localized (per request: safety vs recall; 0: off)

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.min_confidence) <= 1.0:
            raise ValueError(f"EngineConfig.min_confidence must be in [0, 1], got {self.min_confidence!r}")


SECTIONS = {"models": Models, "retrieval": Retrieval, "keypoints": Keypoints,
            "hypotheses": Hypotheses, "alignment": Alignment, "verification": Verification}
#: flat option name -> (section, field); the flat names are those of the sections' fields
#: but for the detector, whose flat name "keypoints" is older than the section.
FLAT = {("keypoints" if f.name == "detector" else f.name): (s, f.name)
        for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)}

#: Named presets, hloc's ``confs`` manner: the flat keys a preset sets (every key any preset
#: names is set by each: to the preset's value, else the default). They are choices, not
#: measured claims: ``fast`` tries fewer references and starts (no pooled, spread or deep
#: PnP: a view far from every database image, or an aliased place, is more often not
#: localized); ``wide_baseline`` widens every PnP source (the deep PnP visits 20 places:
#: 100 ranks) and allows more alignments (slower where the first starts fail). All of them
#: change query-time keys only, so a request may name one (``options={"preset": ...}``).
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "fast": {"num_references": 5, "max_hypotheses": 4, "pnp_pool_size": 1, "pnp_spread_max": 0,
             "deep_references": 0},
    "wide_baseline": {"num_references": 20, "max_hypotheses": 12, "pnp_pool_size": 12,
                      "pnp_pool_seeds": 5, "pnp_spread_max": 12, "deep_references": 100},
}
PRESET_KEYS = sorted({k for p in PRESETS.values() for k in p})


def _valid() -> list[str]:
    return ["preset", *SECTIONS, *(k for k in FLAT if k not in SECTIONS)]


@dataclass(frozen=True, init=False)
class EngineConfig:
    preset: str
    models: Models
    retrieval: Retrieval
    keypoints: Keypoints
    hypotheses: Hypotheses
    alignment: Alignment
    verification: Verification

    def __init__(self, preset: str = "default", **keys: Any):
        if preset not in PRESETS:
            raise ValueError(f"unknown engine preset {preset!r}; valid: {list(PRESETS)}")
        values: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        for key, value in {**PRESETS[preset], **_flatten(keys)}.items():
            s, f = FLAT[key]
            values[s][f] = value
        object.__setattr__(self, "preset", preset)
        for s, cls in SECTIONS.items():
            object.__setattr__(self, s, cls(**values[s]))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "EngineConfig":
        """From a plain mapping (flat keys, sections, ``preset``); unknown keys raise
        ValueError listing the valid ones."""
        return cls(**dict(d or {}))

    def replace(self, **changes: Any) -> "EngineConfig":
        """A copy with ``changes`` (flat keys or sections; unknown keys raise like
        ``from_dict``). ``preset=NAME`` sets the keys of ``PRESET_KEYS`` to that preset's
        values first (per request: the server's other choices stay)."""
        base = self.to_dict()
        del base["preset"]
        preset = changes.pop("preset", None)
        if preset is not None:
            if preset not in PRESETS:
                raise ValueError(f"unknown engine preset {preset!r}; valid: {list(PRESETS)}")
            default = EngineConfig().to_dict()
            base.update({k: PRESETS[preset].get(k, default[k]) for k in PRESET_KEYS})
        new = EngineConfig(**{**base, **_flatten(changes)})
        object.__setattr__(new, "preset", preset or self.preset)
        return new

    def to_dict(self) -> dict[str, Any]:
        """The flat form: ``preset`` and every flat key with its value (``from_dict`` of it
        gives an equal config)."""
        return {"preset": self.preset, **{k: getattr(getattr(self, s), f) for k, (s, f) in FLAT.items()}}

    def sections(self) -> dict[str, dict[str, Any]]:
        """The nested form: ``{"preset": ..., section: {field: value}}``."""
        return {"preset": self.preset,
                **{s: dataclasses.asdict(getattr(self, s)) for s in SECTIONS}}

    def __getattr__(self, name: str) -> Any:
        """A flat key's value (``config.loss_scale``); ``config.keypoints`` is the section
        (the detector: ``config.keypoints.detector``)."""
        if name in FLAT:
            s, f = FLAT[name]
            return getattr(object.__getattribute__(self, s), f)
        raise AttributeError(f"EngineConfig has no attribute {name!r}")


def _is_section(key: str, value: Any) -> bool:
    return key in SECTIONS and (key != "keypoints" or isinstance(value, (Mapping, Keypoints)))


def flat_keys(keys: Mapping[str, Any]) -> dict[str, Any]:
    """Options as flat keys: sections unpacked, ``preset`` left out (it changes no fixed
    key); unknown keys raise ValueError listing the valid ones."""
    return _flatten({k: v for k, v in keys.items() if k != "preset"})


def _flatten(keys: Mapping[str, Any]) -> dict[str, Any]:
    """Flat keys and sections -> flat keys (a flat key given beside its section wins);
    unknown keys raise ValueError listing the valid ones."""
    unknown = sorted(set(keys) - set(SECTIONS) - set(FLAT))
    if unknown:
        raise ValueError(f"unknown engine option(s) {unknown}; valid: {_valid()}")
    out: dict[str, Any] = {}
    for key, value in keys.items():
        if _is_section(key, value):
            names = {f: k for k, (s, f) in FLAT.items() if s == key}
            out.update({names[f]: v for f, v in _section_items(key, value).items()})
    out.update({k: v for k, v in keys.items() if not _is_section(k, v)})
    return out


def _section_items(name: str, value: Any) -> dict[str, Any]:
    """A section given as a mapping or as its dataclass -> its fields; unknown ones raise."""
    cls = SECTIONS[name]
    if isinstance(value, cls):
        return dataclasses.asdict(value)
    if not isinstance(value, Mapping):
        raise ValueError(f"engine option {name!r} is a section: a mapping of {[f.name for f in dataclasses.fields(cls)]}")
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(value) - set(fields))
    if unknown:
        raise ValueError(f"unknown engine option(s) {unknown} in section {name!r}; valid: {fields}")
    return dict(value)
