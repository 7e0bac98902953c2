"""Layers moved from one grid onto another: shifted on a shared lattice, else resampled."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.grid.spec import GridSpec


def lattice_offset(old: GridSpec, new: GridSpec) -> tuple[int, int] | None:
    """(dx, dy) with old cell (ix, iy) = new cell (ix + dx, iy + dy), when the lattices agree."""
    if not math.isclose(old.resolution, new.resolution, rel_tol=1e-9) or not math.isclose(
        old.origin[2], new.origin[2], abs_tol=1e-9
    ):
        return None
    g = new.world_to_grid([old.origin[:2]])[0]
    rx, ry = round(g[0]), round(g[1])
    if abs(g[0] - rx) > 1e-6 or abs(g[1] - ry) > 1e-6:
        return None
    return int(rx), int(ry)


def shift_layer(
    src: npt.NDArray[Any], offset: tuple[int, int], shape: tuple[int, int], fill: float
) -> npt.NDArray[Any]:
    """Place ``src`` at cell offset (dx, dy) in a new array of ``shape`` (cropping as needed)."""
    out = np.full(shape, fill, dtype=src.dtype)
    dx, dy = offset
    h, w = src.shape
    x0, y0 = max(0, dx), max(0, dy)
    x1, y1 = min(shape[1], dx + w), min(shape[0], dy + h)
    if x1 > x0 and y1 > y0:
        out[y0:y1, x0:x1] = src[y0 - dy : y1 - dy, x0 - dx : x1 - dx]
    return out


def rehome_layer(
    src: npt.NDArray[Any], old: GridSpec, new: GridSpec, fill: float
) -> npt.NDArray[Any]:
    """A layer on spec ``old`` placed on spec ``new``: shifted exactly when both share a cell
    lattice (same resolution and yaw, origins a whole number of cells apart), else resampled
    to the nearest cell; cells outside the old grid get ``fill``."""
    if old == new:
        return src.copy()
    offset = lattice_offset(old, new)
    if offset is not None:
        return shift_layer(src, offset, new.shape, fill)
    return resample_layer(src, old, new, fill)


def resample_layer(
    src: npt.NDArray[Any], old: GridSpec, new: GridSpec, fill: float
) -> npt.NDArray[Any]:
    """Resample a layer onto another spec, keeping every observation.

    Each new cell takes the old cell under its centre; then every observed old cell (value !=
    ``fill``) is also folded, by maximum, into the new cell under its own centre, so a coarser
    grid keeps small obstacles (conservative for occupancy: larger values are more occupied) and
    a cell left unknown by the centre sample takes the observations inside it.
    """
    iy, ix = np.mgrid[0 : new.height, 0 : new.width]
    centres = new.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
    oc = old.world_to_cell(centres)
    ok = old.contains(oc)
    out = np.full(new.width * new.height, fill, dtype=src.dtype)
    out[ok] = src[oc[ok, 1], oc[ok, 0]]
    sy, sx = np.nonzero(src != fill)
    if len(sx):
        cells = new.world_to_cell(old.cell_to_world(np.stack([sx, sy], axis=1)))
        inside = new.contains(cells)
        flat = cells[inside, 1] * new.width + cells[inside, 0]
        best = np.full(out.shape, -np.inf)
        np.maximum.at(best, flat, src[sy[inside], sx[inside]].astype(np.float64))
        has = np.isfinite(best)
        take = has & ((out == fill) | (best > out))
        out[take] = best[take].astype(src.dtype)
    return out.reshape(new.shape)
