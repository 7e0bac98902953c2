"""What a session accepts: the bounds of its grid and its stored settings."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from augmap.errors import InputError
from augmap.grid.occupancy import LogOddsParams
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import UNKNOWN_OPTIONS
from augmap.merge.policy import MergeThresholds, Policy

#: Bounds of a session's grid (checked before anything is stored): resolution (m/cell), cells,
#: and the origin's distance from the frame's origin (m).
MIN_RESOLUTION = 1e-3
MAX_RESOLUTION = 1e3
MAX_CELLS = 64_000_000
MAX_ORIGIN_M = 1e7
#: Largest robot or inflation radius (m).
MAX_RADIUS_M = 100.0
#: The attributes that hold the map state (replaced, never mutated, by a re-homing).


def check_spec(spec: GridSpec, what: str = "map") -> GridSpec:
    """Refuse a grid a session cannot hold: resolution, size and origin within the bounds above.

    Raises:
        InputError: naming the field and the bound.
    """
    if not (MIN_RESOLUTION <= spec.resolution <= MAX_RESOLUTION):
        raise InputError(
            f"{what}: resolution {spec.resolution:.6g} m/cell is outside "
            f"{MIN_RESOLUTION:g}..{MAX_RESOLUTION:g} m/cell"
        )
    cells = spec.width * spec.height
    if cells == 0 or cells > MAX_CELLS:
        raise InputError(
            f"{what}: a grid of {spec.width} x {spec.height} cells is outside 1..{MAX_CELLS} cells"
        )
    x, y, _ = spec.origin
    if abs(x) > MAX_ORIGIN_M or abs(y) > MAX_ORIGIN_M:
        raise InputError(
            f"{what}: origin ({x:.6g}, {y:.6g}) m is farther than {MAX_ORIGIN_M:g} m from the "
            "frame's origin"
        )
    return spec


@dataclass
class SessionSettings:
    """The settings a session stores: merge policy, costmap parameters, HMD log-odds."""

    policy: Policy = Policy.DEFAULT
    robot_radius: float = 0.0
    inflation_radius: float = 0.0
    cost_scaling_factor: float = 3.0
    unknown: str = "unknown"
    inflate_keepout: bool = False
    thresholds: MergeThresholds = field(default_factory=MergeThresholds)
    hmd_params: LogOddsParams = field(default_factory=LogOddsParams)

    def to_json(self) -> dict[str, Any]:
        p = self.hmd_params
        return {
            "policy": self.policy.value,
            "robot_radius": self.robot_radius,
            "inflation_radius": self.inflation_radius,
            "cost_scaling_factor": self.cost_scaling_factor,
            "unknown": self.unknown,
            "inflate_keepout": self.inflate_keepout,
            "merge_thresholds": [self.thresholds.occupied, self.thresholds.free],
            "hmd_params": [p.p_hit, p.p_miss, p.p_min, p.p_max, p.occupied_thresh, p.free_thresh],
        }

    @staticmethod
    def from_json(d: Any) -> SessionSettings:
        """From the stored JSON; InputError names what cannot be read."""
        if not isinstance(d, dict):
            raise InputError(f"settings: expected a JSON object, got {type(d).__name__}")
        try:
            return SessionSettings._from_dict(d)
        except (TypeError, ValueError, IndexError, KeyError) as e:
            raise InputError(f"settings: {e}") from None

    @staticmethod
    def _from_dict(d: dict[str, Any]) -> SessionSettings:
        th = d.get("merge_thresholds", [65, 25])
        hp = d.get("hmd_params")
        return SessionSettings(
            Policy.parse(d.get("policy", "default")),
            float(d.get("robot_radius", 0.0)),
            float(d.get("inflation_radius", 0.0)),
            float(d.get("cost_scaling_factor", 3.0)),
            str(d.get("unknown", "unknown")),
            bool(d.get("inflate_keepout", False)),
            MergeThresholds(int(th[0]), int(th[1])),
            LogOddsParams(*hp) if hp else LogOddsParams(),
        )

    def check(self) -> None:
        for name in ("robot_radius", "inflation_radius", "cost_scaling_factor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("robot_radius", "inflation_radius"):
            v = getattr(self, name)
            if v > MAX_RADIUS_M:
                raise InputError(f"{name} must be at most {MAX_RADIUS_M:g} m, got {v!r}")
        if self.unknown not in UNKNOWN_OPTIONS:
            raise InputError(
                f"unknown must be one of {', '.join(UNKNOWN_OPTIONS)}, got {self.unknown!r}"
            )
