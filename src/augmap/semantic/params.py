"""Parameters of the semantic fusion, and reading them from ``KEY=VALUE`` strings."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from augmap.errors import InputError
from augmap.semantic.projection import Model


@dataclass(frozen=True, slots=True)
class FusionParams:
    """Parameters of :class:`SemanticFusion` (probabilities, metres, counts).

    Attributes:
        p_hit: P(object in the cell | its detection's points land there), one observation.
        p_miss: P(object in the cell | the cell is observed holding unlabelled points).
        p_empty: P(object in the cell | only floor seen in the cell).
        p_min, p_max: clamps of the per-cell probability.
        threshold: a cell belongs to an object while its probability is at least this.
        band: (zmin, zmax) obstacle height band, map z (m); points below zmin are floor.
        min_points: points a cell needs in one frame to count as observed (or seen empty).
        label_fraction: share of a cell's band points that must carry a detection for the cell
            to be part of the detection's hypothesis.
        min_cells: objects with fewer cells are tracked but not reported.
        min_views: objects seen in fewer frames are not reported.
        associate_iou: least association score (IoU with the object's visible part, times the
            class weight) for a detection to join an object.
        merge_gap: gaps up to this many cells inside a detection's cells are bridged when its
            main group is taken (a surface sampled in sparse rows stays one group).
        footprint_trim: share of an object's point weight left outside each side of its
            footprint (see :mod:`augmap.semantic.footprint`).
        model: projection model, "pinhole" or "angle".
        stride: project every stride-th pixel row and column.
        max_range: ignore depth beyond this (m).
    """

    p_hit: float = 0.75
    p_miss: float = 0.4
    p_empty: float = 0.3
    p_min: float = 0.05
    p_max: float = 0.98
    threshold: float = 0.6
    band: tuple[float, float] = (0.05, 2.0)
    min_points: int = 2
    label_fraction: float = 0.3
    min_cells: int = 2
    min_views: int = 1
    associate_iou: float = 0.25
    merge_gap: int = 1
    footprint_trim: float = 0.02
    model: Model = "pinhole"
    stride: int = 1
    max_range: float = 8.0

    def __post_init__(self) -> None:
        for name in ("p_hit", "p_miss", "p_empty", "p_min", "p_max", "threshold"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise InputError(f"fusion parameter {name} must be in (0, 1), got {v!r}")
        if self.p_hit <= 0.5 or self.p_miss >= 0.5 or self.p_empty >= 0.5:
            raise InputError("fusion needs p_hit > 0.5 and p_miss, p_empty < 0.5")
        if not self.p_min < self.threshold < self.p_max:
            raise InputError(
                f"fusion needs p_min < threshold < p_max, got {self.p_min}, {self.threshold}, "
                f"{self.p_max}"
            )
        if self.band[0] > self.band[1]:
            raise InputError(f"fusion band must have zmin <= zmax, got {self.band!r}")
        if not 0.0 < self.associate_iou <= 1.0:
            raise InputError(f"fusion associate_iou must be in (0, 1], got {self.associate_iou}")
        if not 0.0 <= self.footprint_trim < 0.25:
            raise InputError(
                f"fusion footprint_trim must be in [0, 0.25), got {self.footprint_trim}"
            )
        if not 0.0 < self.label_fraction <= 1.0:
            raise InputError(f"fusion label_fraction must be in (0, 1], got {self.label_fraction}")
        for name in ("min_points", "min_cells", "min_views", "stride"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"fusion {name} must be >= 1, got {getattr(self, name)}")
        if int(self.merge_gap) < 0:
            raise InputError(f"fusion merge_gap must be >= 0, got {self.merge_gap}")
        if self.model not in ("pinhole", "angle"):
            raise InputError(f"fusion model must be pinhole or angle, got {self.model!r}")
        if not self.max_range > 0:
            raise InputError(f"fusion max_range must be > 0 m, got {self.max_range}")


def parse_fusion_options(items: Sequence[str], base: FusionParams | None = None) -> FusionParams:
    """:class:`FusionParams` from ``KEY=VALUE`` strings (the CLI's ``--fusion``), on ``base``.

    Numbers, booleans and ``band=ZMIN,ZMAX`` are parsed to the field's type; errors name the
    key, the value and the accepted keys.
    """
    import dataclasses

    p = base or FusionParams()
    fields = {f.name: f for f in dataclasses.fields(FusionParams)}
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep:
            raise InputError(f"--fusion must be KEY=VALUE, got {item!r}")
        if key not in fields:
            raise InputError(
                f"--fusion: unknown setting {key!r}; known: {', '.join(sorted(fields))}"
            )
        cur = getattr(p, key)
        raw = raw.strip()
        try:
            if isinstance(cur, bool):
                if raw.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError(raw)
                val: Any = raw.lower() in ("true", "1", "yes")
            elif isinstance(cur, int):
                val = int(raw)
            elif isinstance(cur, float):
                val = float(raw)
                if not math.isfinite(val):
                    raise ValueError(raw)
            elif isinstance(cur, tuple):
                val = tuple(float(v) for v in raw.replace(",", " ").split())
                if len(val) != len(cur):
                    raise ValueError(raw)
            else:
                val = raw
        except ValueError:
            raise InputError(
                f"--fusion {key}: cannot read {raw!r} as {type(cur).__name__}"
                + (f" of {len(cur)} numbers" if isinstance(cur, tuple) else "")
            ) from None
        changes[key] = val
    return replace(p, **changes) if changes else p
