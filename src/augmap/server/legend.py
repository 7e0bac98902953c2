"""The colours of the web editor, taken from the ones the pictures use (``GET /api/legend``).

The browser draws every layer with these colours, so the editor and the pictures of
``augmap merge`` / ``/api/export`` never disagree: occupancy greys and the costmap shades from
:mod:`augmap.grid.render` (as lookup tables, computed by the same functions that colour the
pictures), one colour per source from :data:`augmap.merge.policy.SOURCE_COLOURS` (the headset,
human edits, objects and moving obstacles are drawn in the colour of the source they are), the
keep-out tint, and the class colours of :mod:`augmap.semantic.palette` for the classes shown.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from augmap.grid.render import (
    COSTMAP_LEGEND,
    FREE_RGB,
    KEEPOUT_RGB,
    OCCUPIED_RGB,
    UNKNOWN_RGB,
    costmap_rgb,
    layer_rgb,
)
from augmap.merge.policy import SOURCE_COLOURS, SOURCE_NAMES, Source, source_legend
from augmap.semantic.palette import class_colours, palette

RGB = tuple[int, int, int]

#: how much a free cell is tinted by the overlay that freed it (as merged.png tints them)
FREE_TINT = 0.3

#: the editor's overlays: which source each one is, and what it draws
OVERLAYS: dict[str, tuple[Source, str]] = {
    "hmd": (Source.HMD, "headset (virtual LiDAR)"),
    "edits": (Source.HUMAN, "human edit"),
    "objects": (Source.OBJECTS, "semantic object"),
    "dynamic": (Source.DYNAMIC, "moving obstacle (predicted)"),
}


def _rgb(c: Iterable[int]) -> list[int]:
    return [int(v) for v in c]


def _tint(c: RGB) -> list[int]:
    w = np.array(FREE_RGB, dtype=np.float64)
    return _rgb(np.rint(w * (1 - FREE_TINT) + np.array(c) * FREE_TINT))


def legend(classes: Iterable[str] = ()) -> dict[str, Any]:
    """Every colour the editor draws with, and the legend it shows.

    Returns:
        ``occupancy``: ``lut`` (101 RGB for values 0..100) and ``unknown``, ``free``,
        ``occupied``; ``costmap``: ``lut`` (256 RGB, nav2 values) and ``legend``; ``sources``:
        id, name, colour for each :class:`Source`; ``overlays``: per layer, the colour of its
        occupied and of its free cells; ``keepout``; ``classes``: a colour per class name given;
        ``palette``: the class palette; ``items``: the legend rows (label, colour, group).
    """
    occ = layer_rgb(np.arange(101, dtype=np.int16).reshape(1, -1))[0]
    cost = costmap_rgb(np.arange(256, dtype=np.int16).reshape(1, -1))[0]
    overlays = {
        name: {
            "source": int(src),
            "label": label,
            "occupied": _rgb(SOURCE_COLOURS[src]),
            "free": _tint(SOURCE_COLOURS[src]),
        }
        for name, (src, label) in OVERLAYS.items()
    }
    cls = {k: "#{:02x}{:02x}{:02x}".format(*v) for k, v in class_colours(classes).items()}
    items: list[dict[str, Any]] = [
        {"group": "map", "label": "free", "colour": _rgb(FREE_RGB)},
        {"group": "map", "label": "occupied", "colour": _rgb(OCCUPIED_RGB)},
        {"group": "map", "label": "unknown", "colour": _rgb(UNKNOWN_RGB)},
    ]
    for name, o in overlays.items():
        items.append({"group": name, "label": f"{o['label']}: occupied", "colour": o["occupied"]})
        if name in ("hmd", "edits"):
            items.append({"group": name, "label": f"{o['label']}: free", "colour": o["free"]})
    items.append({"group": "keepout", "label": "keep-out zone", "colour": _rgb(KEEPOUT_RGB)})
    items += [
        {"group": "costmap", "label": it.label, "colour": _rgb(it.colour)} for it in COSTMAP_LEGEND
    ]
    items += [{"group": "objects", "label": k, "colour": v} for k, v in cls.items()]
    return {
        "occupancy": {
            "lut": [_rgb(c) for c in occ],
            "free": _rgb(FREE_RGB),
            "occupied": _rgb(OCCUPIED_RGB),
            "unknown": _rgb(UNKNOWN_RGB),
        },
        "costmap": {
            "lut": [_rgb(c) for c in cost],
            "legend": [{"label": it.label, "colour": _rgb(it.colour)} for it in COSTMAP_LEGEND],
        },
        "sources": [
            {"id": int(k), "name": SOURCE_NAMES[k], "colour": _rgb(c)}
            for k, c in SOURCE_COLOURS.items()
        ],
        "source_legend": [{"label": it.label, "colour": _rgb(it.colour)} for it in source_legend()],
        "overlays": overlays,
        "keepout": _rgb(KEEPOUT_RGB),
        "classes": cls,
        "palette": ["#{:02x}{:02x}{:02x}".format(*c) for c in palette()],
        "items": items,
    }
