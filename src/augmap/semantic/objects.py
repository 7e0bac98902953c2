"""The fused object: what :class:`~augmap.semantic.fusion.SemanticFusion` reports per instance.

Kept apart from the fusion so that readers and writers of objects (GeoJSON, pictures, the
patrol's change monitor) depend on the record only, not on the fusion machinery.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from augmap.merge.objects import FOOTPRINT_ACTIONS, ObjectAction, ObjectFootprint


@dataclass(frozen=True)
class SemanticObject:
    """A fused object in the map frame.

    Attributes:
        id: stable id (> 0).
        class_name: its most probable class.
        polygon: footprint, a shapely Polygon in map metres.
        centroid: (x, y) metres, the polygon's centroid.
        area: the polygon's area, m^2.
        confidence: the probability of ``class_name`` (see ``class_probabilities``).
        views: frames in which a detection was associated with it (times seen).
        first_seen, last_seen: stamps of the first and latest such frame.
        action: what it does to the merged map.
        cells: grid cells of its footprint evidence.
        class_probabilities: class -> probability over every class it was detected as.
    """

    id: int
    class_name: str
    polygon: Any
    centroid: tuple[float, float]
    area: float
    confidence: float
    views: int
    first_seen: float
    last_seen: float
    action: ObjectAction
    cells: int
    class_probabilities: Mapping[str, float] = field(default_factory=dict)

    @property
    def times_seen(self) -> int:
        """The number of frames it was seen in (``views``)."""
        return self.views

    def footprint_points(self) -> list[tuple[float, float]]:
        """The exterior ring (x, y) in metres, without the repeated closing point."""
        coords = list(self.polygon.exterior.coords)
        return [(float(x), float(y)) for x, y in coords[:-1]]

    def history(self) -> dict[str, Any]:
        """The object's history as plain JSON values (id, class, seen, probabilities)."""
        return {
            "id": self.id,
            "class": self.class_name,
            "first_seen": round(float(self.first_seen), 3),
            "last_seen": round(float(self.last_seen), 3),
            "times_seen": self.views,
            "class_probabilities": {
                k: round(float(v), 4) for k, v in self.class_probabilities.items()
            },
        }

    def footprint(self) -> ObjectFootprint | None:
        """The object as a merge input, or None when its action is not a footprint
        ("dynamic") or its polygon has fewer than 3 points."""
        if self.action.value not in FOOTPRINT_ACTIONS:
            return None
        if self.polygon is None or self.polygon.is_empty or self.polygon.geom_type != "Polygon":
            return None
        pts = self.footprint_points()
        if len(pts) < 3:
            return None
        return ObjectFootprint(str(self.id), self.class_name, tuple(pts), self.action)
