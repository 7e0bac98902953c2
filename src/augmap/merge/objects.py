"""Object footprints as merge inputs, and the one vocabulary of what an object does to the map.

An object (a table from the semantic fusion, a staircase drawn by hand, a door read from a
file) enters the merge as an :class:`ObjectFootprint`: an id, a class, a polygon in map-frame
metres and an :class:`ObjectAction`:

===========  =================================================================================
``occupy``   an obstacle the LiDAR may not see (a table top, a chair's seat): lethal cells
``free``     traversable although a sensor may say otherwise (an open door, a rug)
``keepout``  the robot must not enter (a staircase, a wet floor): the keep-out mask
``ignore``   a label only: nothing changes in the map
``dynamic``  something that moves (a person): not a footprint but live obstacle cells
===========  =================================================================================

Older files spell ``occupy`` as ``occupied`` and ``free`` as ``passable``;
:meth:`ObjectAction.parse` accepts both spellings. ``dynamic`` objects never become footprints
(the session takes them as live obstacles, ``Session.set_dynamic``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from augmap.errors import InputError


class ObjectAction(StrEnum):
    """What an object does to the merged map (see the module docstring)."""

    OCCUPY = "occupy"
    FREE = "free"
    KEEPOUT = "keepout"
    IGNORE = "ignore"
    DYNAMIC = "dynamic"

    @classmethod
    def parse(cls, value: object, where: str = "action") -> ObjectAction:
        """The action named by ``value`` (also the older spellings "occupied", "passable").

        Raises:
            InputError: naming ``where`` and the accepted words.
        """
        if isinstance(value, ObjectAction):
            return value
        if isinstance(value, str):
            v = value.strip().lower()
            v = _ALIASES.get(v, v)
            for a in cls:
                if a.value == v:
                    return a
        words = ", ".join(a.value for a in cls)
        raise InputError(f"{where} must be one of {words}, got {value!r}")


_ALIASES = {"occupied": "occupy", "passable": "free", "keep-out": "keepout", "keep_out": "keepout"}

ACTIONS: tuple[str, ...] = tuple(a.value for a in ObjectAction)
"""Every action word."""

FOOTPRINT_ACTIONS: tuple[str, ...] = ("occupy", "free", "keepout", "ignore")
"""The actions a static footprint may carry (``dynamic`` objects are live obstacles instead)."""

DEFAULT_ACTIONS: dict[str, ObjectAction] = {
    "person": ObjectAction.DYNAMIC,
    "people": ObjectAction.DYNAMIC,
    "pedestrian": ObjectAction.DYNAMIC,
    "dog": ObjectAction.DYNAMIC,
    "cat": ObjectAction.DYNAMIC,
    "robot": ObjectAction.DYNAMIC,
    "door": ObjectAction.FREE,
    "doorway": ObjectAction.FREE,
    "open_door": ObjectAction.FREE,
    "rug": ObjectAction.FREE,
    "carpet": ObjectAction.FREE,
    "mat": ObjectAction.FREE,
    "floor": ObjectAction.IGNORE,
    "ceiling": ObjectAction.IGNORE,
    "wall": ObjectAction.IGNORE,
    "window": ObjectAction.IGNORE,
}
"""Built-in class -> action table; classes not listed (table, chair, desk, ...) occupy."""


def action_for(
    class_name: str,
    table: Mapping[str, str | ObjectAction] | None = None,
    default: str | ObjectAction = ObjectAction.OCCUPY,
) -> ObjectAction:
    """The action of a class: the table's entry, else the built-in one, else ``default``."""
    if table is not None and class_name in table:
        return ObjectAction.parse(table[class_name], f"action of class {class_name!r}")
    if class_name in DEFAULT_ACTIONS:
        return DEFAULT_ACTIONS[class_name]
    return ObjectAction.parse(default, "default action")


@dataclass(frozen=True, slots=True)
class ObjectFootprint:
    """An object's footprint on the map (map-frame metres) and what it does to the map.

    Attributes:
        id: the object's id (a string: fused objects use their number).
        class_name: its class.
        polygon: the outer ring, (x, y) metres, at least 3 points (no repeated closing point
            needed).
        action: one of :data:`FOOTPRINT_ACTIONS` (strings are parsed, older spellings too).
    """

    id: str
    class_name: str
    polygon: tuple[tuple[float, float], ...]
    action: ObjectAction = ObjectAction.OCCUPY

    def __post_init__(self) -> None:
        pts = tuple((float(x), float(y)) for x, y in self.polygon)
        object.__setattr__(self, "polygon", pts)
        if len(pts) < 3:
            raise InputError(
                f"object {self.id!r}: field 'polygon' needs >= 3 points, got {len(pts)}"
            )
        if not all(math.isfinite(v) for p in pts for v in p):
            raise InputError(f"object {self.id!r}: field 'polygon' must hold finite numbers")
        try:
            act = ObjectAction.parse(self.action, f"object {self.id!r}: field 'action'")
        except InputError:
            act = None
        if act is None or act.value not in FOOTPRINT_ACTIONS:
            raise InputError(
                f"object {self.id!r}: field 'action' must be one of "
                f"{', '.join(FOOTPRINT_ACTIONS)}, got {self.action!r}"
            )
        object.__setattr__(self, "action", act)

    def to_json(self) -> dict[str, Any]:
        """``{"id", "class_name", "polygon": [[x, y], ...], "action"}``."""
        return {
            "id": self.id,
            "class_name": self.class_name,
            "polygon": [list(p) for p in self.polygon],
            "action": self.action.value,
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> ObjectFootprint:
        """From ``{"id", "class_name", "polygon": [[x, y], ...], "action"}`` (InputError names
        the missing or malformed field)."""
        if not isinstance(d, dict):
            raise InputError(f"object: expected a JSON object, got {type(d).__name__}")
        for key in ("id", "class_name", "polygon"):
            if key not in d:
                raise InputError(f"object {d.get('id')!r}: missing field '{key}'")
        poly = d["polygon"]
        if not isinstance(poly, list | tuple) or not all(
            isinstance(p, list | tuple)
            and len(p) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)
            for p in poly
        ):
            raise InputError(f"object {d['id']!r}: field 'polygon' must be [[x, y], ...] numbers")
        return ObjectFootprint(
            str(d["id"]),
            str(d["class_name"]),
            tuple((float(x), float(y)) for x, y in poly),
            d.get("action", "occupy"),
        )

    def bbox(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) metres."""
        a = np.asarray(self.polygon)
        return (
            float(a[:, 0].min()),
            float(a[:, 1].min()),
            float(a[:, 0].max()),
            float(a[:, 1].max()),
        )


__all__ = [
    "ACTIONS",
    "DEFAULT_ACTIONS",
    "FOOTPRINT_ACTIONS",
    "ObjectAction",
    "ObjectFootprint",
    "action_for",
]
