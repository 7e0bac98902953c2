"""Footprints that fit the object: polygons in metres from an object's projected points.

An object's points (the band points of every detection fused into it, on a fine lattice with
counts) are turned into a polygon by its class's shape:

- ``rectangle``: the oriented rectangle of least area that leaves a share ``trim`` of the
  point weight outside each of its sides (tables, chairs, beds, cabinets: furniture is boxes);
- ``hull``: the convex polygon of 32 sides that leaves ``trim`` outside each side (bins, plants,
  lamps and classes nobody listed);
- ``cells``: the union of the object's cells (the grid's own resolution).

The trim is what makes a fit robust: the outermost points of a set gathered over many views are
the worst ones (depth noise grows with range, masks bleed a pixel onto the background, and
each view's pose error shifts its points), so the extreme points overshoot the object's edge
by a few noise widths, and the trimmed extent does not. The cell union, by contrast, grows by up
to a cell on each side, which is what capped small objects' IoU (a 45 cm chair on 5 cm cells).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError

Shape = Literal["rectangle", "hull", "cells"]
SHAPES: tuple[str, ...] = ("rectangle", "hull", "cells")

_BOXES = (
    "table",
    "desk",
    "chair",
    "cabinet",
    "bed",
    "night_stand",
    "nightstand",
    "sofa",
    "couch",
    "dresser",
    "bookshelf",
    "shelf",
    "counter",
    "box",
    "bag",
    "monitor",
    "tv",
    "bathtub",
    "refrigerator",
    "fridge",
    "oven",
    "microwave",
    "whiteboard",
    "door",
    "glass_partition",
)
DEFAULT_SHAPES: dict[str, Shape] = dict.fromkeys(_BOXES, "rectangle")
"""Built-in class -> shape table; classes not listed get ``hull``."""


def shape_for(class_name: str, table: Mapping[str, str] | None = None) -> Shape:
    """The footprint shape of a class: the table's entry, else the built-in one, else hull."""
    if table is not None and class_name in table:
        return parse_shape(table[class_name], f"shape of class {class_name!r}")
    return DEFAULT_SHAPES.get(class_name, "hull")


def parse_shape(value: object, where: str = "shape") -> Shape:
    """A shape name, checked."""
    if isinstance(value, str) and value in SHAPES:
        return value  # type: ignore[return-value]
    raise InputError(f"{where} must be one of {', '.join(SHAPES)}, got {value!r}")


_SEARCH_POINTS = 1500


def _weighted_quantiles(
    proj: npt.NDArray[np.float64], w: npt.NDArray[np.float64], qs: tuple[float, ...]
) -> npt.NDArray[np.float64]:
    """Per row of ``proj`` (A, N), the weighted quantiles ``qs``: (A, len(qs))."""
    order = np.argsort(proj, axis=1)
    ps = np.take_along_axis(proj, order, axis=1)
    cw = np.cumsum(w[order], axis=1)
    total = cw[:, -1:]
    out = np.empty((proj.shape[0], len(qs)))
    for j, q in enumerate(qs):
        idx = (cw < q * total).sum(axis=1)
        idx = np.minimum(idx, proj.shape[1] - 1)
        out[:, j] = ps[np.arange(proj.shape[0]), idx]
    return out


def trimmed_rectangle(
    xy: npt.ArrayLike, weights: npt.ArrayLike | None = None, trim: float = 0.02
) -> npt.NDArray[np.float64]:
    """The (4, 2) corners of the least-area oriented rectangle that leaves ``trim`` of the weight
    outside each side (orientation searched in 5 degree steps, then refined to 0.5 degree)."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    c0 = np.average(p, axis=0, weights=w)
    p = p - c0
    qs = (trim, 1.0 - trim)

    def extents(angles: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], ...]:
        ca, sa = np.cos(angles), np.sin(angles)
        u = _weighted_quantiles(np.outer(ca, p[:, 0]) + np.outer(sa, p[:, 1]), w, qs)
        v = _weighted_quantiles(np.outer(-sa, p[:, 0]) + np.outer(ca, p[:, 1]), w, qs)
        area = (u[:, 1] - u[:, 0]) * (v[:, 1] - v[:, 0])
        return area, u, v

    # the orientation from an evenly strided subset (the points come in raster order, so the
    # subset covers the object evenly); the extents from every point
    full_p, full_w = p, w
    if len(p) > _SEARCH_POINTS:
        idx = np.linspace(0, len(p) - 1, _SEARCH_POINTS).astype(np.int64)
        p, w = p[idx], w[idx]
    coarse = np.radians(np.arange(0.0, 90.0, 5.0))
    area, _, _ = extents(coarse)
    a0 = coarse[int(np.argmin(area))]
    fine = a0 + np.radians(np.arange(-5.0, 5.01, 0.5))
    area, _, _ = extents(fine)
    th = float(fine[int(np.argmin(area))])
    p, w = full_p, full_w
    _, u, v = extents(np.array([th]))
    (u0, u1), (v0, v1) = u[0], v[0]
    ca, sa = math.cos(th), math.sin(th)
    uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
    return np.column_stack([uv[:, 0] * ca - uv[:, 1] * sa, uv[:, 0] * sa + uv[:, 1] * ca]) + c0


def trimmed_hull(
    xy: npt.ArrayLike, weights: npt.ArrayLike | None = None, trim: float = 0.02, sides: int = 32
) -> npt.NDArray[np.float64]:
    """The (sides, 2) vertices of the convex polygon whose sides leave ``trim`` of the weight
    outside each (half-planes along ``sides`` evenly spaced directions)."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    c0 = np.average(p, axis=0, weights=w)
    p = p - c0
    th = np.arange(sides) * (2.0 * math.pi / sides)
    n = np.column_stack([np.cos(th), np.sin(th)])
    d = _weighted_quantiles(n @ p.T, w, (1.0 - trim,))[:, 0]
    # vertex i: the intersection of the lines of directions i and i + 1
    n2 = np.roll(n, -1, axis=0)
    d2 = np.roll(d, -1)
    det = n[:, 0] * n2[:, 1] - n[:, 1] * n2[:, 0]
    x = (d * n2[:, 1] - d2 * n[:, 1]) / det
    y = (n[:, 0] * d2 - n2[:, 0] * d) / det
    return np.column_stack([x, y]) + c0


def fit_polygon(
    xy: npt.ArrayLike,
    weights: npt.ArrayLike | None,
    shape: Shape,
    trim: float,
) -> Any:
    """A shapely Polygon of the points by ``shape`` ("rectangle" or "hull"), or None when the
    points span no area (fewer than 3 or collinear)."""
    import shapely
    from shapely.geometry import Polygon

    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 3:
        return None
    ring = (
        trimmed_rectangle(p, weights, trim)
        if shape == "rectangle"
        else trimmed_hull(p, weights, trim)
    )
    if not np.isfinite(ring).all():
        return None
    poly = Polygon(ring)
    if not poly.is_valid:
        poly = shapely.convex_hull(poly)
    if poly.geom_type != "Polygon" or poly.area <= 0:
        return None
    return poly
