"""Polygons on a grid: the cells a shapely polygon covers (map frame, metres)."""

from __future__ import annotations

from typing import Any

import numpy as np

from augmap.grid.spec import GridSpec
from augmap.typing import BoolArray

__all__ = ["rasterize_polygon"]


def rasterize_polygon(spec: GridSpec, polygon: Any) -> BoolArray:
    """(H, W) cells whose centres lie inside a shapely polygon (map metres)."""
    import shapely

    out = np.zeros(spec.shape, dtype=bool)
    if polygon is None or polygon.is_empty:
        return out
    win = spec.window(polygon.bounds)
    if win.empty:
        return out
    ix = np.arange(win.ix0, win.ix1)
    iy = np.arange(win.iy0, win.iy1)
    gx, gy = np.meshgrid(ix, iy)
    xy = spec.cell_to_world(np.stack([gx.ravel(), gy.ravel()], axis=1))
    inside = shapely.contains_xy(polygon, xy[:, 0], xy[:, 1])
    out[win.slices] = inside.reshape(win.height, win.width)
    return out
