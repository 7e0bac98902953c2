"""What a session accepts: the bounds of its grid and its stored settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from augmap.errors import InputError
from augmap.grid.occupancy import LogOddsParams
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams
from augmap.merge.policy import MergeThresholds, Policy

#: Bounds of a session's grid (checked before anything is stored): resolution (m/cell), cells,
#: and the origin's distance from the frame's origin (m).
MIN_RESOLUTION = 1e-3
MAX_RESOLUTION = 1e3
MAX_CELLS = 64_000_000
MAX_ORIGIN_M = 1e7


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


@dataclass(frozen=True)
class SessionSettings:
    """The settings a session stores: merge policy and thresholds, costmap, HMD log-odds.

    Stored as one flat JSON object (the costmap's fields at the top level, as they always were).
    """

    policy: Policy = Policy.DEFAULT
    costmap: CostmapParams = field(default_factory=CostmapParams)
    thresholds: MergeThresholds = field(default_factory=MergeThresholds)
    hmd_params: LogOddsParams = field(default_factory=LogOddsParams)

    def to_json(self) -> dict[str, Any]:
        """The settings as the flat JSON object the store keeps."""
        p = self.hmd_params
        return {
            "policy": self.policy.value,
            **self.costmap.to_json(),
            "merge_thresholds": [self.thresholds.occupied, self.thresholds.free],
            "hmd_params": [p.p_hit, p.p_miss, p.p_min, p.p_max, p.occupied_thresh, p.free_thresh],
        }

    @staticmethod
    def from_json(d: Any) -> SessionSettings:
        """From the stored JSON (validated); InputError names what cannot be read."""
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
            CostmapParams.from_json(d),
            MergeThresholds(int(th[0]), int(th[1])),
            LogOddsParams(*hp) if hp else LogOddsParams(),
        )
