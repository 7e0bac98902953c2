"""Moving a layer from one :class:`GridSpec` onto another (re-homing and resampling).

A layer is re-homed when the map grows or moves (a new robot map, an imported map on another
grid). Two cases:

- **Same lattice** (same resolution and yaw, origins a whole number of cells apart): the layer
  is *shifted* exactly, cell for cell (:func:`augmap.grid.spec.embed`); nothing is
  interpolated.
- **Different lattice**: the layer is *resampled* (:func:`resample`) with one rule, chosen for
  occupancy: every target cell takes the source cell under its centre, and then every observed
  source cell (value != ``fill``) is folded, by maximum, into the target cell under its own
  centre.

Why the maximum: layers here are ordered so that a larger value is more occupied (ROS int8
-1 unknown < 0 free < 100 occupied, log-odds, nav2 costs). Sampling only the centre drops an
obstacle thinner than the target cell whenever it misses the centre (a 5 cm table leg vanishes on
a 10 cm grid about three times in four), and a planner then drives through it; the maximum
keeps it, at the price of making a coarser map slightly more occupied (the conservative error for
navigation, the same choice nav2's costmap layers make when they combine by maximum). A target
cell whose centre falls on unobserved source (``fill``) takes the observations inside it, so
observed space does not shrink either. When the target is finer, every target cell gets exactly
its centre sample (each source centre lands in one target cell, with its own value).
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from augmap.grid.spec import GridSpec, embed

__all__ = ["lattice_offset", "rehome_layer", "resample"]

_T = TypeVar("_T", bound=np.generic)


def lattice_offset(old: GridSpec, new: GridSpec) -> tuple[int, int] | None:
    """(dx, dy) with old cell (ix, iy) = new cell (ix + dx, iy + dy), when the lattices agree.

    The lattices agree when the resolutions and yaws are equal and the old origin lies on a
    cell corner of the new grid (to 1e-6 cell); otherwise ``None``.
    """
    if not math.isclose(old.resolution, new.resolution, rel_tol=1e-9) or not math.isclose(
        old.origin[2], new.origin[2], abs_tol=1e-9
    ):
        return None
    g = new.world_to_grid([old.origin[:2]])[0]
    rx, ry = round(g[0]), round(g[1])
    if abs(g[0] - rx) > 1e-6 or abs(g[1] - ry) > 1e-6:
        return None
    return int(rx), int(ry)


def resample(src: npt.NDArray[_T], old: GridSpec, new: GridSpec, fill: float) -> npt.NDArray[_T]:
    """``src`` (on ``old``) resampled onto ``new``, keeping every observation (module docstring).

    Args:
        src: ``(old.height, old.width)`` layer; larger values are more occupied.
        old: the spec of ``src``.
        new: the target spec (any resolution, origin or yaw).
        fill: the value of unobserved cells, in ``src`` and for target cells outside ``old``.

    Returns:
        ``(new.height, new.width)`` array of ``src.dtype``.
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


def rehome_layer(
    src: npt.NDArray[_T], old: GridSpec, new: GridSpec, fill: float
) -> npt.NDArray[_T]:
    """A layer on spec ``old`` placed on spec ``new`` (a copy; ``src`` is not changed).

    Shifted exactly when both specs share a cell lattice (:func:`lattice_offset`), else
    :func:`resample`\\ d; cells outside the old grid get ``fill``.
    """
    if old == new:
        return src.copy()
    offset = lattice_offset(old, new)
    if offset is not None:
        return embed(src, offset, new.shape, fill)
    return resample(src, old, new, fill)
