"""Exact grid ray traversal (Amanatides & Woo) and log-odds beam updates, numba-compiled.

All coordinates here are *continuous cell coordinates* (cell (i, j) covers [i, i+1) x [j, j+1));
:class:`augmap.grid.spec.GridSpec.world_to_grid` converts metres to them. A segment visits every
cell whose interior it passes through, in order (a segment through a lattice corner steps
diagonally: the two cells beside the corner share only a point with it); the part outside the
grid is clipped away.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

# crossings closer than this (in segment parameter) count as one lattice-corner crossing
_TIE = 1e-9


@njit(cache=True, inline="always")
def _clip(x0: float, y0: float, x1: float, y1: float, w: int, h: int) -> tuple[bool, float, float]:
    """Liang-Barsky clip of the segment against [0, w] x [0, h]: (inside, t_enter, t_exit)."""
    t0 = 0.0
    t1 = 1.0
    dx = x1 - x0
    dy = y1 - y0
    for k in range(4):
        if k == 0:
            p, q = -dx, x0
        elif k == 1:
            p, q = dx, w - x0
        elif k == 2:
            p, q = -dy, y0
        else:
            p, q = dy, h - y0
        if p == 0.0:
            if q < 0.0:
                return False, 0.0, 0.0
        else:
            r = q / p
            if p < 0.0:
                if r > t1:
                    return False, 0.0, 0.0
                t0 = max(t0, r)
            else:
                if r < t0:
                    return False, 0.0, 0.0
                t1 = min(t1, r)
    return t0 <= t1, t0, t1


@njit(cache=True)
def trace_into(
    x0: float,
    y0: float,
    x1: float,
    y1: float,
    w: int,
    h: int,
    out_x: npt.NDArray[np.int64],
    out_y: npt.NDArray[np.int64],
) -> tuple[int, bool]:
    """Fill out_x/out_y with the cells the segment visits inside the grid (numba, for kernels).

    Other numba kernels (the headset's sweep) call this directly with their own buffers, which
    must hold at least w + h + 3 cells. Returns (count, ends_inside): ends_inside is True when
    the last cell written is the cell that contains (x1, y1).
    """
    ok, t0, t1 = _clip(x0, y0, x1, y1, w, h)
    if not ok:
        return 0, False
    dx = x1 - x0
    dy = y1 - y0
    # the start cell is taken just inside the clipped segment, so that entering the grid
    # exactly at a lattice corner does not pick a cell the segment only touches
    ts = t0 + min(_TIE, 0.5 * (t1 - t0))
    px = x0 + ts * dx
    py = y0 + ts * dy
    ix = min(max(int(math.floor(px)), 0), w - 1)
    iy = min(max(int(math.floor(py)), 0), h - 1)
    if dx > 0:
        sx = 1
        tdx = 1.0 / dx
        tmx = ((ix + 1) - x0) / dx
    elif dx < 0:
        sx = -1
        tdx = -1.0 / dx
        tmx = (ix - x0) / dx
    else:
        sx = 0
        tdx = math.inf
        tmx = math.inf
    if dy > 0:
        sy = 1
        tdy = 1.0 / dy
        tmy = ((iy + 1) - y0) / dy
    elif dy < 0:
        sy = -1
        tdy = -1.0 / dy
        tmy = (iy - y0) / dy
    else:
        sy = 0
        tdy = math.inf
        tmy = math.inf
    n = 0
    cap = out_x.shape[0]
    out_x[n] = ix
    out_y[n] = iy
    n += 1
    while n < cap:
        if tmx < tmy - _TIE:
            if tmx >= t1:
                break
            ix += sx
            tmx += tdx
        elif tmy < tmx - _TIE:
            if tmy >= t1:
                break
            iy += sy
            tmy += tdy
        else:
            # exactly through a lattice corner: the two side cells are only touched at a point
            if tmx >= t1:
                break
            ix += sx
            iy += sy
            tmx += tdx
            tmy += tdy
        if ix < 0 or ix >= w or iy < 0 or iy >= h:
            break
        out_x[n] = ix
        out_y[n] = iy
        n += 1
    ends_inside = (
        t1 >= 1.0 and int(math.floor(x1)) == out_x[n - 1] and int(math.floor(y1)) == out_y[n - 1]
    )
    return n, ends_inside


def trace_cells(
    x0: float, y0: float, x1: float, y1: float, width: int, height: int
) -> npt.NDArray[np.int64]:
    """Cells (N, 2) as (ix, iy) visited by a segment in cell coordinates, in order, clipped."""
    cap = int(abs(math.floor(x1) - math.floor(x0)) + abs(math.floor(y1) - math.floor(y0))) + 3
    cap = min(cap, width + height + 3)
    ox = np.empty(cap, dtype=np.int64)
    oy = np.empty(cap, dtype=np.int64)
    n, _ = trace_into(float(x0), float(y0), float(x1), float(y1), int(width), int(height), ox, oy)
    return np.stack([ox[:n], oy[:n]], axis=1)


@njit(cache=True)
def update_beams(
    logodds: npt.NDArray[np.float32],
    origins: npt.NDArray[np.float64],
    ends: npt.NDArray[np.float64],
    hits: npt.NDArray[np.bool_],
    l_free: float,
    l_occ: float,
    l_min: float,
    l_max: float,
) -> int:
    """Log-odds update of ``logodds[iy, ix]`` from beams in cell coordinates.

    Every cell a beam passes through before its end gets ``l_free``; the end cell gets ``l_occ``
    when ``hits[i]`` (and ``l_free`` otherwise: max-range beams clear but do not mark). Values
    are clamped to [l_min, l_max]. ``origins`` is (N, 2) or (1, 2). Returns cells updated.
    """
    h, w = logodds.shape
    nb = ends.shape[0]
    cap = w + h + 3
    ox = np.empty(cap, dtype=np.int64)
    oy = np.empty(cap, dtype=np.int64)
    total = 0
    single = origins.shape[0] == 1
    for b in range(nb):
        k = 0 if single else b
        n, inside = trace_into(origins[k, 0], origins[k, 1], ends[b, 0], ends[b, 1], w, h, ox, oy)
        if n == 0:
            continue
        last = n - 1 if (inside and hits[b]) else n
        for i in range(last):
            v = logodds[oy[i], ox[i]] + l_free
            logodds[oy[i], ox[i]] = l_min if v < l_min else v
        if last < n:
            v = logodds[oy[last], ox[last]] + l_occ
            logodds[oy[last], ox[last]] = l_max if v > l_max else v
        total += n
    return total
