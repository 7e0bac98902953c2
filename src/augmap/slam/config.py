"""SLAM configuration: one set of documented defaults for every log, loadable from YAML.

The settings come in sections, one per stage of the pipeline:

* ``range`` - which readings become points (range limits, no-returns, voxel filter);
* ``motion`` - which scans become graph nodes (motion filter) and how odometry is modelled;
* ``local`` - local SLAM: submap grids, the correlative search and the refinement;
* ``loop`` - loop-closure search and verification;
* ``graph`` - the pose graph's noise model and its optimisation;
* ``map`` - the output occupancy map.

Defaults follow Cartographer's 2D trajectory builder and pose graph (``trajectory_builder_2d.lua``,
``pose_graph.lua``) where they carry over; the graph's noise model is expressed as standard
deviations (GTSAM) instead of Ceres weights. ``SlamConfig.to_yaml()`` writes the file with each
field's documentation as a comment. YAML files may be nested by section (``loop: {min_score:
0.6}``) or use the flat names of earlier versions (``loop_min_score: 0.6``); both are read.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from augmap.errors import InputError

__all__ = [
    "FLAT_KEYS",
    "RETIRED_KEYS",
    "GraphConfig",
    "LocalConfig",
    "LoopConfig",
    "MapConfig",
    "MotionConfig",
    "RangeConfig",
    "SlamConfig",
]


def _f(default: Any, doc: str, flat: str) -> Any:
    return field(default=default, metadata={"doc": doc, "flat": flat})


def _positive(section: str, obj: object, names: tuple[str, ...]) -> None:
    for name in names:
        v = getattr(obj, name)
        if v <= 0:
            raise InputError(f"SLAM setting {section}.{name} = {v!r} must be > 0")


def _finite(section: str, obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if isinstance(v, bool):
            continue
        if isinstance(v, int | float) and not math.isfinite(float(v)):
            raise InputError(f"SLAM setting {section}.{f.name} = {v!r} must be finite")


def _unit_open(section: str, obj: object, names: tuple[str, ...]) -> None:
    for name in names:
        v = getattr(obj, name)
        if not 0.0 < v < 1.0:
            raise InputError(f"SLAM setting {section}.{name} = {v!r} must be in (0, 1)")


@dataclass(frozen=True)
class RangeConfig:
    """Which readings become points."""

    min_range: float = _f(0.0, "returns at or below this range are dropped (m)", "min_range")
    max_range: float = _f(30.0, "returns beyond this range are not used as hits (m)", "max_range")
    no_return_margin: float = _f(
        0.05, "readings >= range_max - margin are no-returns (m)", "no_return_margin"
    )
    missing_data_ray_length: float = _f(
        0.0,
        "free-space ray length for no-return beams; 0 = no-returns clear nothing (m)",
        "missing_data_ray_length",
    )
    voxel_filter_size: float = _f(
        0.025, "one return per voxel of this size (m)", "voxel_filter_size"
    )

    def __post_init__(self) -> None:
        _finite("range", self)
        _positive("range", self, ("max_range",))


@dataclass(frozen=True)
class MotionConfig:
    """Which scans become graph nodes, and how far odometry is believed."""

    max_distance: float = _f(
        0.2, "a scan becomes a node after this travel (m)", "motion_max_distance"
    )
    max_angle: float = _f(1.0, "... or this rotation (deg)", "motion_max_angle")
    max_time: float = _f(
        5.0, "... or this time since the last node (s); 0 = never by time", "motion_max_time"
    )
    odom_fault_z: float = _f(
        5.0,
        "an odometry step is rejected (the scan is matched in the laser-only window around "
        "the constant-velocity prediction instead) when the scan fits the wide window's pose "
        "better than any pose of the odometry window by this many standard errors (paired "
        "test over the scan's points; 5 = a 5-sigma significance); tested once "
        "odom_trust_min_scans moving scans were matched",
        "odom_fault_z",
    )
    rotation_prior: str = _f(
        "auto",
        "with odometry, what the local match's heading follows: auto = the odometry prediction "
        "while odometry proves accurate (the running RMS and bias share of its heading innovation "
        "under odom_trust_rms and odom_trust_bias), else the scan; search = the scan only; "
        "prediction = the odometry prediction (the *_trusted weights); without odometry always "
        "the scan",
        "local_rotation_prior",
    )
    odom_trust_rms: float = _f(
        0.46,
        "auto: odometry is trusted while the running RMS of its heading innovation (search "
        "heading minus prediction) is below this (deg; 10% hysteresis)",
        "odom_trust_rms",
    )
    odom_trust_bias: float = _f(
        0.2,
        "auto: ... and its running mean is below this fraction of the RMS (a steady heading "
        "bias is not trusted)",
        "odom_trust_bias",
    )
    odom_trust_window: float = _f(
        1000.0, "auto: horizon of that running RMS (moving scans)", "odom_trust_window"
    )
    odom_trust_min_scans: int = _f(
        50, "auto: moving scans matched before odometry can be trusted", "odom_trust_min_scans"
    )

    def __post_init__(self) -> None:
        _finite("motion", self)
        _positive(
            "motion",
            self,
            (
                "odom_fault_z",
                "odom_trust_rms",
                "odom_trust_bias",
                "odom_trust_window",
            ),
        )
        if self.rotation_prior not in ("auto", "search", "prediction"):
            raise InputError(
                f"SLAM setting motion.rotation_prior = {self.rotation_prior!r} "
                "must be search, prediction or auto"
            )


@dataclass(frozen=True)
class LocalConfig:
    """Local SLAM: submaps, the correlative search and the refinement."""

    resolution: float = _f(0.05, "submap and output map cell size (m)", "resolution")
    submap_scans: int = _f(
        90,
        "scans inserted into a submap before the next one starts; each submap holds 2x this many",
        "submap_scans",
    )
    p_hit: float = _f(0.55, "hit probability of submap cells", "p_hit")
    p_miss: float = _f(0.49, "miss probability of submap cells", "p_miss")
    p_min: float = _f(0.1, "lower probability clamp; unknown cells read as this", "p_min")
    p_max: float = _f(0.9, "upper probability clamp", "p_max")
    csm_enabled: bool = _f(True, "real-time correlative search before refinement", "csm_enabled")
    csm_linear_window: float = _f(
        0.1, "correlative search half window, with odometry (m)", "csm_linear_window"
    )
    csm_angular_window: float = _f(
        10.0, "correlative search half window, with odometry (deg)", "csm_angular_window"
    )
    csm_min_angle_step: float = _f(
        0.2,
        "finest angular step of the search (deg); the refinement resolves below it",
        "csm_min_angle_step",
    )
    csm_linear_window_no_odom: float = _f(
        0.3,
        "half window without odometry, or when the scan rejects an odometry step (m)",
        "csm_linear_window_no_odom",
    )
    csm_angular_window_no_odom: float = _f(
        35.0, "half window without odometry (deg)", "csm_angular_window_no_odom"
    )
    csm_translation_cost: float = _f(
        10.0, "score *= exp(-(w_t |dt| + w_r |dtheta|)^2): w_t", "csm_translation_cost"
    )
    csm_rotation_cost: float = _f(1.0, "... w_r (per rad)", "csm_rotation_cost")
    csm_rotation_cost_trusted: float = _f(
        40.0,
        "w_r while the heading follows the odometry prediction (motion.rotation_prior)",
        "csm_rotation_cost_trusted",
    )
    csm_translation_cost_no_odom: float = _f(
        1.0,
        "w_t without odometry (the constant-velocity guess is weaker than odometry)",
        "csm_translation_cost_no_odom",
    )
    csm_rotation_cost_no_odom: float = _f(0.1, "w_r without odometry", "csm_rotation_cost_no_odom")
    csm_yaw_margin: float = _f(
        0.0,
        "with odometry: search angles scoring within this relative margin of the best are "
        "ambiguous; the one closest to the prediction's heading wins (0 = plain argmax; off by "
        "default: it follows biased odometry, see docs/slam-notes.md)",
        "csm_yaw_margin",
    )
    occupied_weight: float = _f(1.0, "refinement: weight of the grid term", "local_occupied_weight")
    translation_weight: float = _f(
        10.0, "refinement: weight pulling to the predicted translation", "local_translation_weight"
    )
    rotation_weight: float = _f(
        40.0,
        "refinement: weight of the rotation prior (to the search's heading) when the scan leads",
        "local_rotation_weight",
    )
    rotation_weight_trusted: float = _f(
        400.0, "... with rotation_prior: prediction", "local_rotation_weight_trusted"
    )
    iterations: int = _f(20, "refinement iterations", "local_iterations")

    def __post_init__(self) -> None:
        _finite("local", self)
        _positive("local", self, ("resolution", "submap_scans", "iterations"))
        _unit_open("local", self, ("p_hit", "p_miss", "p_min", "p_max"))
        if not self.p_min < self.p_miss < 0.5 < self.p_hit < self.p_max:
            raise InputError(
                "SLAM settings need p_min < p_miss < 0.5 < p_hit < p_max, got "
                f"{self.p_min}, {self.p_miss}, {self.p_hit}, {self.p_max}"
            )


@dataclass(frozen=True)
class LoopConfig:
    """Loop-closure search and verification."""

    enabled: bool = _f(True, "search loop closures against finished submaps", "loop_enabled")
    min_score: float = _f(
        0.55, "accept a branch-and-bound match above this score", "loop_min_score"
    )
    max_distance: float = _f(
        15.0, "only pairs of node and submap this close (m)", "loop_max_distance"
    )
    distance_to: str = _f(
        "trajectory",
        "what max_distance is measured to: the submap's own trajectory (trajectory) or its "
        "origin (origin, as Cartographer)",
        "loop_distance_to",
    )
    sampling_ratio: float = _f(
        0.3, "fraction of candidate pairs searched, per submap", "loop_sampling_ratio"
    )
    linear_window: float = _f(
        7.0, "largest linear half window of the search (m)", "loop_linear_window"
    )
    angular_window: float = _f(30.0, "largest angular half window (deg)", "loop_angular_window")
    min_linear_window: float = _f(
        1.0, "half window right after a loop closure (m)", "loop_min_linear_window"
    )
    min_angular_window: float = _f(
        10.0, "angular half window right after a closure (deg)", "loop_min_angular_window"
    )
    window_growth: float = _f(
        0.05,
        "window growth per metre travelled without a closure (m/m; the angle grows in proportion)",
        "loop_window_growth",
    )
    depth: int = _f(
        7, "branch-and-bound pyramid depth (coarsest cell = 2^(d-1) cells)", "loop_depth"
    )
    max_point_range: float = _f(
        15.0,
        "points farther than this are not used in the loop-closure search (m)",
        "loop_max_point_range",
    )
    occupied_weight: float = _f(20.0, "loop refinement: grid weight", "loop_occupied_weight")
    translation_weight: float = _f(
        10.0, "loop refinement: translation prior weight", "loop_translation_weight"
    )
    rotation_weight: float = _f(
        1.0, "loop refinement: rotation prior weight", "loop_rotation_weight"
    )
    iterations: int = _f(10, "loop refinement iterations", "loop_iterations")
    prior_sigma: float = _f(
        0.1,
        "how well a node's position is known in a submap it was just tied to (m, 1 sigma)",
        "loop_prior_sigma",
    )
    drift_rate: float = _f(
        0.02,
        "local SLAM's position drift per metre travelled (1 sigma; the search window grows at "
        "2.5x this)",
        "loop_drift_rate",
    )
    consistency_z: float = _f(
        4.0,
        "a match is kept only if it moves the node by at most this many sigmas of that "
        "uncertainty (prior_sigma + drift_rate x travel since the node and submap were tied)",
        "loop_consistency_z",
    )
    ambiguity_margin: float = _f(
        0.1,
        "a match is checked for a rival: the best distinct pose (ambiguity_radius away) scoring "
        "within this share of the best score",
        "loop_ambiguity_margin",
    )
    ambiguity_radius: float = _f(
        0.5,
        "poses farther than this from the best match count as another place (m)",
        "loop_ambiguity_radius",
    )
    unique_z: float = _f(
        5.0,
        "a match with a rival is kept only if the scan fits it better than the rival by this "
        "many standard errors (paired test over the scan's points; corridors and repeated doors "
        "give rivals that fit as well)",
        "loop_unique_z",
    )
    pairwise: bool = _f(
        False,
        "a match enters the graph only when another match of the same submap, from a node "
        "within prior_sigma / drift_rate of path, implies the same submap pose in the local "
        "frame (within consistency_z sigmas of the drift between the two nodes)",
        "loop_pairwise",
    )
    outlier_chi2: float = _f(
        16.27,
        "after the final optimisation a closure is removed when its squared whitened residual "
        "exceeds this chi-square value (3 degrees of freedom; 16.27 = the 0.1% tail) times the "
        "noise scale estimated from all closures (their median residual)",
        "loop_outlier_chi2",
    )

    def __post_init__(self) -> None:
        _finite("loop", self)
        _positive("loop", self, ("depth", "max_distance", "max_point_range", "outlier_chi2"))
        _unit_open("loop", self, ("min_score", "ambiguity_margin"))
        _positive("loop", self, ("ambiguity_radius", "unique_z", "prior_sigma", "consistency_z"))
        if not 0.0 <= self.sampling_ratio <= 1.0:
            raise InputError(
                f"SLAM setting loop.sampling_ratio = {self.sampling_ratio!r} must be in [0, 1]"
            )
        if self.distance_to not in ("trajectory", "origin"):
            raise InputError(
                f"SLAM setting loop.distance_to = {self.distance_to!r} must be trajectory or origin"
            )
        if self.depth > 12:
            raise InputError(f"SLAM setting loop.depth = {self.depth} must be <= 12")


@dataclass(frozen=True)
class GraphConfig:
    """The pose graph: noise model (standard deviations) and optimisation."""

    optimize_every_n_nodes: int = _f(
        90,
        "optimise the graph after this many new nodes; 0 = only at the end",
        "optimize_every_n_nodes",
    )
    optimize_iterations: int = _f(
        3, "Levenberg-Marquardt iterations per optimisation", "optimize_iterations"
    )
    final_iterations: int = _f(200, "iterations of the final optimisation", "final_iterations")
    intra_sigma_xy: float = _f(0.02, "node-in-submap constraint std (m)", "intra_sigma_xy")
    intra_sigma_yaw: float = _f(0.5, "node-in-submap constraint std (deg)", "intra_sigma_yaw")
    loop_sigma_xy: float = _f(0.005, "loop-closure constraint std (m)", "loop_sigma_xy")
    loop_sigma_yaw: float = _f(0.125, "loop-closure constraint std (deg)", "loop_sigma_yaw")
    loop_huber: float = _f(3.0, "Huber threshold of loop closures (whitened units)", "loop_huber")
    local_sigma_xy: float = _f(
        0.01, "consecutive-node local-SLAM constraint std (m)", "local_sigma_xy"
    )
    local_sigma_yaw: float = _f(
        0.25, "consecutive-node local-SLAM constraint std (deg)", "local_sigma_yaw"
    )
    odom_sigma_xy: float = _f(
        0.05, "consecutive-node odometry constraint std (m); 0 = off", "odom_sigma_xy"
    )
    odom_sigma_yaw: float = _f(
        2.0, "consecutive-node odometry constraint std (deg)", "odom_sigma_yaw"
    )

    def __post_init__(self) -> None:
        _finite("graph", self)
        _positive("graph", self, ("final_iterations",))


@dataclass(frozen=True)
class MapConfig:
    """The output occupancy map."""

    p_hit: float = _f(0.7, "output map: hit probability", "map_p_hit")
    p_miss: float = _f(0.4, "output map: miss probability", "map_p_miss")

    def __post_init__(self) -> None:
        _finite("map", self)
        _unit_open("map", self, ("p_hit", "p_miss"))


SECTIONS: dict[str, type] = {
    "range": RangeConfig,
    "motion": MotionConfig,
    "local": LocalConfig,
    "loop": LoopConfig,
    "graph": GraphConfig,
    "map": MapConfig,
}

RETIRED_KEYS: frozenset[str] = frozenset()
"""Flat names of earlier versions whose settings no longer exist (the odometry trust test that
:mod:`augmap.slam.odometry` replaced): read and ignored, so old config files still load."""

FLAT_KEYS: dict[str, tuple[str, str]] = {
    f.metadata["flat"]: (sec, f.name) for sec, cls in SECTIONS.items() for f in fields(cls)
}
"""The flat names of earlier versions (``loop_min_score``) -> (section, field)."""


def _coerce(source: str, key: str, default: Any, v: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise InputError(f"{source}: SLAM setting {key} = {v!r} must be true or false")
    elif isinstance(default, int):
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(f"{source}: SLAM setting {key} = {v!r} must be a whole number")
    elif isinstance(default, float):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise InputError(f"{source}: SLAM setting {key} = {v!r} must be a number")
        v = float(v)
    elif isinstance(default, str) and not isinstance(v, str):
        raise InputError(f"{source}: SLAM setting {key} = {v!r} must be text")
    return v


@dataclass(frozen=True)
class SlamConfig:
    """Every tunable of the mapper (units: metres, degrees, seconds, scans), by section.

    ``SlamConfig().replace(loop_enabled=False)`` or ``.replace(**{"loop.enabled": False})``
    changes fields by their flat or dotted names; the flat names also read as attributes
    (``config.max_range`` is ``config.range.max_range``).
    """

    range: RangeConfig = field(default_factory=RangeConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    local: LocalConfig = field(default_factory=LocalConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    map: MapConfig = field(default_factory=MapConfig)

    def __getattr__(self, name: str) -> Any:
        key = FLAT_KEYS.get(name)
        if key is None:
            raise AttributeError(f"SlamConfig has no field {name!r}")
        return getattr(getattr(self, key[0]), key[1])

    # -- I/O -------------------------------------------------------------------------------------
    @staticmethod
    def from_dict(d: dict[str, Any], source: str = "config") -> SlamConfig:
        """From a mapping of sections (``{"loop": {"min_score": 0.6}}``), dotted names
        (``"loop.min_score"``) and/or flat names (``"loop_min_score"``)."""
        changes: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        for k, v in d.items():
            if k in SECTIONS and isinstance(v, dict):
                for sk, sv in v.items():
                    changes[k][str(sk)] = (f"{k}.{sk}", sv)
                continue
            if k in SECTIONS:
                raise InputError(
                    f"{source}: SLAM settings section {k} = {v!r} must be a mapping of its settings"
                )
            if "." in str(k):
                sec, _, name = str(k).partition(".")
                if sec not in SECTIONS:
                    raise InputError(f"{source}: unknown SLAM settings section {sec!r} in {k!r}")
                changes[sec][name] = (str(k), v)
                continue
            if k in RETIRED_KEYS:
                continue
            if k not in FLAT_KEYS:
                raise InputError(
                    f"{source}: unknown SLAM setting {k!r} (augmap slam --help lists the "
                    "options; SlamConfig().to_yaml() writes every setting)"
                )
            sec, name = FLAT_KEYS[k]
            changes[sec][name] = (str(k), v)
        built: dict[str, Any] = {}
        for sec, cls in SECTIONS.items():
            known = {f.name: f for f in fields(cls)}
            kwargs: dict[str, Any] = {}
            for name, (given, v) in changes[sec].items():
                if name not in known:
                    raise InputError(f"{source}: unknown SLAM setting {given!r}")
                default = known[name].default
                assert default is not MISSING
                kwargs[name] = _coerce(source, given, default, v)
            try:
                built[sec] = cls(**kwargs)
            except InputError as e:
                raise InputError(f"{source}: {e}") from None
        return SlamConfig(**built)

    @staticmethod
    def from_yaml(path: str | Path) -> SlamConfig:
        p = Path(path)
        if not p.is_file():
            raise InputError(f"{p}: no such config file")
        from augmap import limits
        from augmap.streams import decode_text, yaml_problem

        try:
            size = p.stat().st_size
            if size > limits.current().max_yaml_bytes:
                raise limits.refuse(f"{p}: SLAM config", size, "max_yaml_bytes", "bytes")
            raw = p.read_bytes()
        except OSError as e:
            raise InputError(f"{p}: cannot read the config file ({e.strerror})") from None
        text = decode_text(p, raw, "a SLAM config (YAML)")
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise InputError(f"{p}: not valid YAML at {yaml_problem(e)}") from None
        except RecursionError:
            raise InputError(f"{p}: not valid YAML (nested too deeply)") from None
        if doc is None:
            doc = {}
        if not isinstance(doc, dict):
            raise InputError(
                f"{p}: a SLAM config is a YAML mapping of settings, got {type(doc).__name__}"
            )
        if "slam" in doc and isinstance(doc["slam"], dict) and len(doc) == 1:
            doc = doc["slam"]
        return SlamConfig.from_dict(doc, str(p))

    def to_dict(self) -> dict[str, Any]:
        """Nested: ``{section: {field: value}}``."""
        return {
            sec: {f.name: getattr(getattr(self, sec), f.name) for f in fields(cls)}
            for sec, cls in SECTIONS.items()
        }

    def to_flat(self) -> dict[str, Any]:
        """The flat names of earlier versions -> value."""
        return {flat: getattr(getattr(self, s), n) for flat, (s, n) in FLAT_KEYS.items()}

    def to_yaml(self) -> str:
        lines = ["# augmap SLAM configuration (units: m, deg, s)"]
        for sec, cls in SECTIONS.items():
            lines.append(f"{sec}:  # {(cls.__doc__ or '').strip()}")
            obj = getattr(self, sec)
            for f in fields(cls):
                v = getattr(obj, f.name)
                val = ("true" if v else "false") if isinstance(v, bool) else repr(v)
                lines.append(f"  {f.name}: {val}  # {f.metadata.get('doc', '')}")
        return "\n".join(lines) + "\n"

    def replace(self, **changes: Any) -> SlamConfig:
        """A copy with fields changed by flat name, dotted name or whole section."""
        d: dict[str, Any] = {}
        sections: dict[str, Any] = {}
        for k, v in changes.items():
            if k in SECTIONS and not isinstance(v, dict):
                if not isinstance(v, SECTIONS[k]):
                    raise InputError(f"SLAM settings section {k} must be a {SECTIONS[k].__name__}")
                sections[k] = v
            else:
                d[k] = v
        base = replace(self, **sections) if sections else self
        merged = base.to_dict()
        for k, v in SlamConfig.from_dict(d).to_dict().items():
            for name, val in v.items():
                if _given(d, k, name):
                    merged[k][name] = val
        return SlamConfig.from_dict(merged)


def _given(d: dict[str, Any], section: str, name: str) -> bool:
    if f"{section}.{name}" in d:
        return True
    if isinstance(d.get(section), dict) and name in d[section]:
        return True
    return any(FLAT_KEYS.get(k) == (section, name) for k in d)
