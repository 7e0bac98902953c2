"""SLAM configuration: one set of documented defaults for every log, loadable from YAML.

Defaults follow Cartographer's 2D trajectory builder and pose graph (``trajectory_builder_2d.lua``,
``pose_graph.lua``) where they carry over; the graph's noise model is expressed as standard
deviations (GTSAM) instead of Ceres weights. ``SlamConfig.to_yaml()`` writes the file with each
field's documentation as a comment.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from augmap.errors import InputError


def _f(default: Any, doc: str) -> Any:
    return field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class SlamConfig:
    """Every tunable of the mapper (units: metres, degrees, seconds, scans)."""

    # -- range data ------------------------------------------------------------------------------
    resolution: float = _f(0.05, "submap and output map cell size (m)")
    min_range: float = _f(0.0, "returns at or below this range are dropped (m)")
    max_range: float = _f(30.0, "returns beyond this range are not used as hits (m)")
    no_return_margin: float = _f(0.05, "readings >= range_max - margin are no-returns (m)")
    missing_data_ray_length: float = _f(
        0.0, "free-space ray length for no-return beams; 0 = no-returns clear nothing (m)"
    )
    voxel_filter_size: float = _f(0.025, "one return per voxel of this size (m)")
    # -- motion filter (which scans become graph nodes) -------------------------------------------
    motion_max_distance: float = _f(0.2, "a scan becomes a node after this travel (m)")
    motion_max_angle: float = _f(1.0, "... or this rotation (deg)")
    motion_max_time: float = _f(5.0, "... or this time since the last node (s)")
    # -- submaps ---------------------------------------------------------------------------------
    submap_scans: int = _f(
        90,
        "scans inserted into a submap before the next one starts; each submap holds 2x this many",
    )
    p_hit: float = _f(0.55, "hit probability of submap cells")
    p_miss: float = _f(0.49, "miss probability of submap cells")
    p_min: float = _f(0.1, "lower probability clamp; unknown cells read as this")
    p_max: float = _f(0.9, "upper probability clamp")
    # -- local matching --------------------------------------------------------------------------
    csm_enabled: bool = _f(True, "real-time correlative search before refinement")
    csm_linear_window: float = _f(0.1, "correlative search half window, with odometry (m)")
    csm_angular_window: float = _f(10.0, "correlative search half window, with odometry (deg)")
    csm_min_angle_step: float = _f(
        0.2, "finest angular step of the search (deg); the refinement resolves below it"
    )
    csm_linear_window_no_odom: float = _f(0.3, "half window when the log has no odometry (m)")
    csm_angular_window_no_odom: float = _f(35.0, "half window without odometry (deg)")
    csm_translation_cost: float = _f(10.0, "score *= exp(-(w_t |dt| + w_r |dtheta|)^2): w_t")
    csm_rotation_cost: float = _f(1.0, "... w_r (per rad)")
    csm_rotation_cost_trusted: float = _f(
        40.0, "w_r while odometry is trusted (see local_rotation_prior)"
    )
    csm_translation_cost_no_odom: float = _f(
        1.0, "w_t without odometry (the constant-velocity guess is weaker than odometry)"
    )
    csm_yaw_margin: float = _f(
        0.0,
        "with odometry: search angles scoring within this relative "
        "margin of the best are ambiguous; the one closest to the "
        "prediction's heading wins (0 = plain argmax; off by default: "
        "it follows biased odometry, see NOTES.md)",
    )
    csm_rotation_cost_no_odom: float = _f(0.1, "w_r without odometry")
    local_occupied_weight: float = _f(1.0, "refinement: weight of the grid term")
    local_translation_weight: float = _f(
        10.0, "refinement: weight pulling to the predicted translation"
    )
    local_rotation_weight: float = _f(40.0, "refinement: weight of the rotation prior")
    local_rotation_weight_trusted: float = _f(400.0, "... while odometry is trusted")
    local_iterations: int = _f(20, "refinement iterations")
    local_rotation_prior: str = _f(
        "auto",
        "with odometry, the refinement's rotation prior pulls "
        "to the search's yaw (search) or to the odometry "
        "prediction (prediction, with the *_trusted weights); "
        "auto = prediction while odometry is trusted (its "
        "heading innovation RMS is under odom_trust_rms); "
        "without odometry always to the search's",
    )
    odom_trust_rms: float = _f(
        0.46,
        "auto: odometry is trusted while the running RMS of its "
        "heading innovation (search heading minus prediction) is "
        "below this (deg; 10% hysteresis)",
    )
    odom_trust_bias: float = _f(
        0.2,
        "auto: ... and its running mean is below this fraction "
        "of the RMS (a steady heading bias is not trusted)",
    )
    odom_trust_window: float = _f(1000.0, "auto: horizon of that running RMS (moving scans)")
    odom_trust_min_scans: int = _f(50, "auto: moving scans matched before odometry can be trusted")
    # -- loop closure ----------------------------------------------------------------------------
    loop_enabled: bool = _f(True, "search loop closures against finished submaps")
    loop_min_score: float = _f(0.55, "accept a branch-and-bound match above this score")
    loop_max_distance: float = _f(15.0, "only pairs of node and submap this close (m)")
    loop_distance_to: str = _f(
        "trajectory",
        "what loop_max_distance is measured to: the "
        "submap's own trajectory (trajectory) or its origin "
        "(origin, as Cartographer)",
    )
    loop_sampling_ratio: float = _f(0.3, "fraction of candidate pairs searched, per submap")
    loop_linear_window: float = _f(7.0, "largest linear half window of the search (m)")
    loop_angular_window: float = _f(30.0, "largest angular half window (deg)")
    loop_min_linear_window: float = _f(1.0, "half window right after a loop closure (m)")
    loop_min_angular_window: float = _f(10.0, "angular half window right after a closure (deg)")
    loop_window_growth: float = _f(
        0.05,
        "window growth per metre travelled without a closure (m/m; the angle grows in proportion)",
    )
    loop_depth: int = _f(7, "branch-and-bound pyramid depth (coarsest cell = 2^(d-1) cells)")
    loop_max_point_range: float = _f(
        15.0, "points farther than this are not used in the loop-closure search (m)"
    )
    loop_occupied_weight: float = _f(20.0, "loop refinement: grid weight")
    loop_translation_weight: float = _f(10.0, "loop refinement: translation prior weight")
    loop_rotation_weight: float = _f(1.0, "loop refinement: rotation prior weight")
    loop_iterations: int = _f(10, "loop refinement iterations")
    # -- pose graph ------------------------------------------------------------------------------
    optimize_every_n_nodes: int = _f(
        90, "optimise the graph after this many new nodes; 0 = only at the end"
    )
    optimize_iterations: int = _f(3, "Levenberg-Marquardt iterations per optimisation")
    final_iterations: int = _f(200, "iterations of the final optimisation")
    intra_sigma_xy: float = _f(0.02, "node-in-submap constraint std (m)")
    intra_sigma_yaw: float = _f(0.5, "node-in-submap constraint std (deg)")
    loop_sigma_xy: float = _f(0.005, "loop-closure constraint std (m)")
    loop_sigma_yaw: float = _f(0.125, "loop-closure constraint std (deg)")
    loop_huber: float = _f(3.0, "Huber threshold of loop closures (whitened units)")
    local_sigma_xy: float = _f(0.01, "consecutive-node local-SLAM constraint std (m)")
    local_sigma_yaw: float = _f(0.25, "consecutive-node local-SLAM constraint std (deg)")
    odom_sigma_xy: float = _f(0.05, "consecutive-node odometry constraint std (m); 0 = off")
    odom_sigma_yaw: float = _f(2.0, "consecutive-node odometry constraint std (deg)")
    # -- output map ------------------------------------------------------------------------------
    map_p_hit: float = _f(0.7, "output map: hit probability")
    map_p_miss: float = _f(0.4, "output map: miss probability")

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool):
                continue
            if isinstance(v, int | float) and not math.isfinite(float(v)):
                raise InputError(f"SLAM setting {f.name} = {v!r} must be finite")
        positive = (
            "resolution",
            "max_range",
            "submap_scans",
            "loop_depth",
            "local_iterations",
            "final_iterations",
            "loop_max_distance",
            "loop_max_point_range",
            "odom_trust_rms",
            "odom_trust_bias",
            "odom_trust_window",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise InputError(f"SLAM setting {name} = {getattr(self, name)!r} must be > 0")
        for name in (
            "p_hit",
            "p_miss",
            "p_min",
            "p_max",
            "map_p_hit",
            "map_p_miss",
            "loop_min_score",
        ):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise InputError(f"SLAM setting {name} = {v!r} must be in (0, 1)")
        if not self.p_min < self.p_miss < 0.5 < self.p_hit < self.p_max:
            raise InputError(
                "SLAM settings need p_min < p_miss < 0.5 < p_hit < p_max, got "
                f"{self.p_min}, {self.p_miss}, {self.p_hit}, {self.p_max}"
            )
        if not 0.0 <= self.loop_sampling_ratio <= 1.0:
            raise InputError(
                f"SLAM setting loop_sampling_ratio = {self.loop_sampling_ratio!r} must be in [0, 1]"
            )
        if self.local_rotation_prior not in ("search", "prediction", "auto"):
            raise InputError(
                f"SLAM setting local_rotation_prior = {self.local_rotation_prior!r} "
                "must be search, prediction or auto"
            )
        if self.loop_distance_to not in ("trajectory", "origin"):
            raise InputError(
                f"SLAM setting loop_distance_to = {self.loop_distance_to!r} "
                "must be trajectory or origin"
            )
        if self.loop_depth > 12:
            raise InputError(f"SLAM setting loop_depth = {self.loop_depth} must be <= 12")

    # -- I/O -------------------------------------------------------------------------------------
    @staticmethod
    def from_dict(d: dict[str, Any], source: str = "config") -> SlamConfig:
        known = {f.name: f for f in fields(SlamConfig)}
        kwargs: dict[str, Any] = {}
        for k, v in d.items():
            if k not in known:
                raise InputError(
                    f"{source}: unknown SLAM setting {k!r} (augmap slam --help lists the "
                    "options; SlamConfig().to_yaml() writes every setting)"
                )
            default = known[k].default
            assert default is not MISSING
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise InputError(f"{source}: SLAM setting {k} = {v!r} must be true or false")
            elif isinstance(default, int):
                if isinstance(v, bool) or not isinstance(v, int):
                    raise InputError(f"{source}: SLAM setting {k} = {v!r} must be a whole number")
            elif isinstance(default, float):
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise InputError(f"{source}: SLAM setting {k} = {v!r} must be a number")
                v = float(v)
            kwargs[k] = v
        try:
            return SlamConfig(**kwargs)
        except InputError as e:
            raise InputError(f"{source}: {e}") from None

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
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def to_yaml(self) -> str:
        lines = ["# augmap SLAM configuration (units: m, deg, s)"]
        for f in fields(self):
            v = getattr(self, f.name)
            val = ("true" if v else "false") if isinstance(v, bool) else repr(v)
            lines.append(f"{f.name}: {val}  # {f.metadata.get('doc', '')}")
        return "\n".join(lines) + "\n"

    def replace(self, **changes: Any) -> SlamConfig:
        d = self.to_dict()
        d.update(changes)
        return SlamConfig.from_dict(d, "SLAM settings")
