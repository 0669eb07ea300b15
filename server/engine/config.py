"""Engine configuration: six small frozen sections, named presets, every default defined once.

``EngineConfig(preset="default", **keys)`` / ``EngineConfig.from_dict(mapping)``: ``keys`` are
the flat option names (``"loss_scale": 0.2``, the form of server configs, localize
``options`` and ``cloudvision eval --engine-option``) or whole sections
(``"alignment": {"loss_scale": 0.2}``); ``"preset"`` names one of ``PRESETS``. The values are
the sections' defaults, then the preset's, then the keys given. Unknown keys raise
ValueError listing the valid ones. Read a value as ``config.alignment.loss_scale`` (or, for
the flat name, ``config.loss_scale``). The stage classes never see this object:
``factory.build_stages`` unpacks it into plain arguments.

What no user would choose is a constant beside the code that uses it (the LM's step
tolerances and divergence guards: ``lm.LMOptions``; the ratio test and the PnP threshold:
``init.SparseInitializer``; the geometry of the spread and pooled PnP and of the reference
pans: ``hypotheses``; the keypoint anchors' scale and gate and the levels aligned from a PnP
start: ``pipeline``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from . import calibration

LOSSES = ("squared", "cauchy", "barron0", "huber")
INDEX_TYPES = ("flat", "ivfpq")
KEYPOINTS = ("orb", "sift")
PNP_METHODS = ("poselib", "usac_fast", "magsac", "usac_default", "ransac")  # server.engine.pnp


def _check(section: Any, positive: tuple = (), above_zero: tuple = (), non_negative: tuple = (),
           choices: dict | None = None) -> None:
    """ValueError naming the flat key (``EngineConfig.<key>``) of the first bad value."""
    for key, valid in (choices or {}).items():
        if getattr(section, key) not in valid:
            raise ValueError(f"EngineConfig.{key}: {getattr(section, key)!r} is not one of {list(valid)}")
    for key in positive:
        if int(getattr(section, key)) < 1:
            raise ValueError(f"EngineConfig.{key} must be >= 1, got {getattr(section, key)!r}")
    for key in above_zero:
        if not float(getattr(section, key)) > 0:
            raise ValueError(f"EngineConfig.{key} must be > 0, got {getattr(section, key)!r}")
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
    align_references: int = 2             # database images nearest a start whose points align
    prior_max_distance_m: float = 5.0     # with a prior: references within this distance ...
    prior_max_angle_deg: float = 60.0     # ... and viewing-direction angle of the prior pose
    index_type: str = "flat"              # "flat" (exact inner product) or "ivfpq" (large maps); ingest
    ivf_nlist: int = 64                   # IVF cells (ivfpq only); ingest
    pq_m: int = 16                        # PQ sub-quantisers (ivfpq only); ingest

    def __post_init__(self) -> None:
        _check(self, positive=("num_references", "align_references", "ivf_nlist", "pq_m"),
               choices={"index_type": INDEX_TYPES})


@dataclass(frozen=True)
class Keypoints:
    """Sparse keypoints: the PnP starts, the anchors, the keypoint evidence of the verdict."""

    use_sparse_init: bool = True          # keypoints and PnP at all (False: dense alignment from reference poses)
    detector: str = "sift"                # flat key "keypoints": "sift" (robust on smooth texture) or "orb" (fast); ingest
    num_keypoints: int = 1000             # per image; ingest
    keypoint_max_side: int | None = 320   # detect on the image resized to this max side; ingest
    pnp_method: str = "poselib"           # PoseLib LO-RANSAC + refinement (server.engine.pnp; bench/README.md: as accurate as OpenCV "magsac" on tum-fr1-rpy / 7-Scenes, 60-150x less time per call); OpenCV: "magsac", "usac_fast", "usac_default", "ransac"

    def __post_init__(self) -> None:
        if self.detector not in KEYPOINTS:
            raise ValueError(f"EngineConfig.keypoints: {self.detector!r} is not one of {list(KEYPOINTS)}")
        _check(self, positive=("num_keypoints",), choices={"pnp_method": PNP_METHODS})


@dataclass(frozen=True)
class Hypotheses:
    """Where the alignment starts (``hypotheses.sources``) and when the search stops."""

    max_hypotheses: int = 8               # alignments per query at most
    early_accept_support: float = 0.5     # the stop rule: settled once an alignment has this support ...
    early_accept_inliers: int = 40        # ... or has min_support and this many keypoint inliers, or pipeline.KEYPOINT_SETTLE_INLIERS (0: both off)
    deadline_ms: float | None = None      # no new alignment once the query has run this long; the best so far is verified (None: no limit)
    pnp_pool_size: int = 8                # wide baseline: matches of this many images of one place pooled (1: off) ...
    pnp_pool_seeds: int = 3               # ... for this many distinct retrieved places ...
    pnp_pool_m: float = 1.5               # ... (seeds this far apart, their images within this)
    pnp_spread_max: int = 8               # aliasing: PnP against this many map images spread around the retrieved places (0: off)
    deep_references: int = 60             # retrieval ranks down to this are pooled too when nothing is supported ...
    deep_places: int = 12                 # ... at most this many places of them (deep_references <= num_references: off)

    def __post_init__(self) -> None:
        if self.deadline_ms is not None and not float(self.deadline_ms) > 0:
            raise ValueError(f"EngineConfig.deadline_ms must be > 0 or None, got {self.deadline_ms!r}")
        _check(self, positive=("max_hypotheses", "pnp_pool_size", "pnp_pool_seeds", "deep_places"),
               above_zero=("pnp_pool_m",),
               non_negative=("deep_references", "early_accept_inliers", "pnp_spread_max"))


@dataclass(frozen=True)
class Alignment:
    """The points aligned and the feature-metric Levenberg-Marquardt."""

    max_points_per_image: int = 3000      # cached reference points per database image; ingest
    max_points: int = 1024                # points aligned per query (after dedupe)
    levels: tuple[int, ...] | None = None # feature levels to use (None: all), any order
    loss: str = "barron0"                 # robust loss on squared feature residual norms
    loss_scale: float = 0.1               # its scale (PixLoc: 0.1)
    lm_max_iterations: int = 30           # per level
    anchor_weight: float = 0.1            # keypoint matches consistent with a PnP start join its LM with this weight each (0: dense alone)
    seed: int = 0                         # for point subsampling

    def __post_init__(self) -> None:
        _check(self, positive=("max_points_per_image", "max_points", "lm_max_iterations"),
               above_zero=("loss_scale",), choices={"loss": LOSSES})
        if self.levels is not None:
            object.__setattr__(self, "levels", tuple(int(x) for x in self.levels))


@dataclass(frozen=True)
class Verification:
    """The verdict (``verify.Verifier``): which alignment wins, and whether to trust it."""

    inlier_threshold: float = 0.5         # squared feature residual norm counted as support
    min_support: float = 0.3              # fraction of points with low residual to accept
    min_confidence: float = calibration.MIN_CONFIDENCE  # P(within 25 cm, 5 deg) below this: not_localized (per request: safety vs recall)
    sparse_fraction: float = 0.3          # results with fewer keypoint inliers than this x the most are out ...
    sparse_min_inliers: int = 8           # ... when the most is at least this
    sparse_accept: int = 20               # keypoint inliers that accept a pose below min_support ...
    sparse_min_support: float = 0.2       # ... if its support is at least this (wide baselines); verify.STRONG_KEYPOINTS x sparse_accept inliers need only verify.WEAK_SUPPORT (blurred real images)

    def __post_init__(self) -> None:
        _check(self, non_negative=("sparse_min_inliers", "sparse_accept"))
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
#: localized); ``wide_baseline`` widens every PnP source and allows more alignments (slower
#: where the first starts fail). All of them change query-time keys only, so a request may
#: name one (``options={"preset": ...}``).
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "fast": {"num_references": 5, "max_hypotheses": 4, "pnp_pool_size": 1, "pnp_spread_max": 0,
             "deep_references": 0},
    "wide_baseline": {"num_references": 20, "max_hypotheses": 12, "pnp_pool_size": 12,
                      "pnp_pool_seeds": 5, "pnp_spread_max": 12, "deep_references": 100,
                      "deep_places": 20},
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
