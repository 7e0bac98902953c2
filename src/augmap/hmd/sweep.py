"""The steps of one virtual-LiDAR sweep after casting, as numba kernels.

:class:`augmap.hmd.sensor.VirtualLidar` runs a sweep in four named steps:

1. **ray generation** (``VirtualLidar.rays``): the yaw sets x pitches about the head;
2. **casting** (``RayEngine.intersect``): first hits in the mesh;
3. **height-band classification** (:func:`classify_rays`): per ray, the stretch of its
   horizontal projection it may clear, whether its hit marks a cell, and where that cell is;
4. **free/occupied update** (:func:`sweep_update`): the cells the sweep marks (hits and the
   strips joining neighbouring hits), the cells it clears (set by set, minus the protected
   stretches and under the height-span rule), and one log-odds update per cell.

Every kernel works in *cell coordinates* of the layer (cell (i, j) covers [i, i+1) x [j, j+1));
distances along a ray set are horizontal metres from the head. ``tests/hmd/test_sweep.py``
holds a slow numpy reference of steps 3 and 4 that the kernels match cell for cell.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap.grid.raytrace import trace_into
from augmap.typing import BoolArray, F32Array, FloatArray, IntArray


class SweepRays(NamedTuple):
    """One sweep's rays after classification (N rays grouped by set, ``set`` non-decreasing).

    Attributes:
        set: index of each ray's yaw set.
        tan: tangent of each ray's pitch.
        a, b: the stretch [a, b] (horizontal m from the head) the ray may clear; none if a > b.
        s: horizontal distance of the ray's marking hit (inf when it marks nothing).
        mark: the ray's hit marks its cell occupied (an in-band hit within range).
        mark_x, mark_y: the marking hit in cell coordinates (NaN when none).
        mark_h: the marking hit's height above the floor (NaN when none).
    """

    set: IntArray
    tan: FloatArray
    a: FloatArray
    b: FloatArray
    s: FloatArray
    mark: BoolArray
    mark_x: FloatArray
    mark_y: FloatArray
    mark_h: FloatArray


class SetLines(NamedTuple):
    """The horizontal lines of the yaw sets: origin (cells) and direction (cells per metre)."""

    ox: float
    oy: float
    ux: FloatArray
    uy: FloatArray


class LogOddsStep(NamedTuple):
    """One update's log-odds increments and clamps, and the free threshold that drops spans."""

    l_free: float
    l_occ: float
    l_min: float
    l_max: float
    l_free_thresh: float


# ------------------------------------------------------------------------------------------------
# step 3: height-band classification


@njit(cache=True)
def classify_rays(
    dist: FloatArray,
    points: FloatArray,
    tri: IntArray,
    cosp: FloatArray,
    tanp: FloatArray,
    head_h: float,
    floor: float,
    max_distance: float,
    z_min: float,
    z_max: float,
    clear_above_band: bool,
    clear_on_miss: bool,
    aff: FloatArray,
    ray_a: FloatArray,
    ray_b: FloatArray,
    ray_s: FloatArray,
    mark: BoolArray,
    mark_g: FloatArray,
    mark_h: FloatArray,
) -> int:
    """Per-ray clearing stretch, mark flag and mark cell coordinates from first hits.

    A ray clears its horizontal projection from the head to its hit (to ``max_distance`` when
    the hit is farther; nothing on a miss unless ``clear_on_miss``), cut to where the ray is at
    or below the band's top unless ``clear_above_band``. A hit within ``max_distance`` whose
    height above the floor lies in [z_min, z_max] marks its cell. ``aff`` (2, 3) maps mesh-frame
    xy to cell coordinates. Returns the number of hits.
    """
    n = dist.shape[0]
    hits = 0
    for i in range(n):
        hit = tri[i] >= 0
        horiz = dist[i] * cosp[i] if hit else math.inf
        if hit:
            hits += 1
        a, b = _clear_stretch(
            hit, horiz, tanp[i], head_h, max_distance, z_max, clear_above_band, clear_on_miss
        )
        ray_a[i] = a
        ray_b[i] = b
        mark[i] = False
        ray_s[i] = math.inf
        mark_g[i, 0] = math.nan
        mark_g[i, 1] = math.nan
        mark_h[i] = math.nan
        if hit and horiz <= max_distance:
            hz = points[i, 2] - floor
            if z_min <= hz <= z_max:
                mark[i] = True
                ray_s[i] = horiz
                mark_h[i] = hz
                x = points[i, 0]
                y = points[i, 1]
                mark_g[i, 0] = aff[0, 0] * x + aff[0, 1] * y + aff[0, 2]
                mark_g[i, 1] = aff[1, 0] * x + aff[1, 1] * y + aff[1, 2]
    return hits


@njit(cache=True, inline="always")
def _clear_stretch(
    hit: bool,
    horiz: float,
    t: float,
    head_h: float,
    max_distance: float,
    z_max: float,
    clear_above_band: bool,
    clear_on_miss: bool,
) -> tuple[float, float]:
    """[a, b] of one ray's clearing (a > b: none); see :func:`classify_rays`."""
    a = 0.0
    b = min(horiz, max_distance)
    if not (hit or clear_on_miss):
        return math.inf, b
    if clear_above_band:
        return a, b
    if head_h <= z_max:
        if t > 0.0:
            b = min(b, (z_max - head_h) / t)
    elif t < 0.0:
        a = max(a, (z_max - head_h) / t)
    else:
        a = math.inf
    return a, b


@njit(cache=True)
def link_segments(
    grid: IntArray,
    points: FloatArray,
    mark_g: FloatArray,
    link_distance: float,
    wrap: bool,
) -> FloatArray:
    """Segments (L, 4) joining in-band hits of neighbouring rays (``grid[set, pitch]`` holds the
    ray index or -1) whose 3D hit points lie within ``link_distance`` (pairs inside one cell
    are left out: their cell is marked by the hits themselves)."""
    ns, npch = grid.shape
    out = np.empty((2 * ns * npch, 4), dtype=np.float64)
    n = 0
    ld2 = link_distance * link_distance
    for k in range(ns):
        for j in range(npch):
            r0 = grid[k, j]
            if r0 < 0:
                continue
            for nb in range(2):
                if nb == 0:
                    if j + 1 >= npch:
                        continue
                    r1 = grid[k, j + 1]
                elif k + 1 < ns:
                    r1 = grid[k + 1, j]
                elif wrap:
                    r1 = grid[0, j]
                else:
                    continue
                if r1 < 0:
                    continue
                dx = points[r0, 0] - points[r1, 0]
                dy = points[r0, 1] - points[r1, 1]
                dz = points[r0, 2] - points[r1, 2]
                same_cell = math.floor(mark_g[r0, 0]) == math.floor(mark_g[r1, 0]) and (
                    math.floor(mark_g[r0, 1]) == math.floor(mark_g[r1, 1])
                )
                if not same_cell and dx * dx + dy * dy + dz * dz <= ld2:
                    out[n, 0] = mark_g[r0, 0]
                    out[n, 1] = mark_g[r0, 1]
                    out[n, 2] = mark_g[r1, 0]
                    out[n, 3] = mark_g[r1, 1]
                    n += 1
    return out[:n]


# ------------------------------------------------------------------------------------------------
# step 4: the free/occupied update


@njit(cache=True, inline="always")
def cell_span(cx: int, cy: int, ox: float, oy: float, ux: float, uy: float) -> tuple[float, float]:
    """Distances (m) along o + s u where the line is inside cell (cx, cy); (inf, -inf) if never."""
    lo = -math.inf
    hi = math.inf
    if ux != 0.0:
        t0 = (cx - ox) / ux
        t1 = (cx + 1 - ox) / ux
        lo = max(lo, min(t0, t1))
        hi = min(hi, max(t0, t1))
    elif not (cx <= ox <= cx + 1):
        return math.inf, -math.inf
    if uy != 0.0:
        t0 = (cy - oy) / uy
        t1 = (cy + 1 - oy) / uy
        lo = max(lo, min(t0, t1))
        hi = min(hi, max(t0, t1))
    elif not (cy <= oy <= cy + 1):
        return math.inf, -math.inf
    return lo, hi


@njit(cache=True)
def sweep_window(rays: SweepRays, lines: SetLines, links: FloatArray, w: int, h: int) -> IntArray:
    """(ix0, iy0, ix1, iy1): the cells any clearing stretch, mark or link of the sweep can reach
    (with the head's cell), clipped to the grid; empty (ix1 <= ix0) when none is inside."""
    gx0 = lines.ox
    gx1 = lines.ox
    gy0 = lines.oy
    gy1 = lines.oy
    for i in range(rays.set.shape[0]):
        if rays.a[i] <= rays.b[i]:
            k = rays.set[i]
            ex = lines.ox + lines.ux[k] * rays.b[i]
            ey = lines.oy + lines.uy[k] * rays.b[i]
            gx0 = min(gx0, ex)
            gx1 = max(gx1, ex)
            gy0 = min(gy0, ey)
            gy1 = max(gy1, ey)
        if rays.mark[i]:
            gx0 = min(gx0, rays.mark_x[i])
            gx1 = max(gx1, rays.mark_x[i])
            gy0 = min(gy0, rays.mark_y[i])
            gy1 = max(gy1, rays.mark_y[i])
    for i in range(links.shape[0]):
        gx0 = min(gx0, links[i, 0], links[i, 2])
        gx1 = max(gx1, links[i, 0], links[i, 2])
        gy0 = min(gy0, links[i, 1], links[i, 3])
        gy1 = max(gy1, links[i, 1], links[i, 3])
    out = np.empty(4, dtype=np.int64)
    out[0] = max(0, int(math.floor(gx0)))
    out[1] = max(0, int(math.floor(gy0)))
    out[2] = min(w, int(math.floor(gx1)) + 1)
    out[3] = min(h, int(math.floor(gy1)) + 1)
    return out


@njit(cache=True)
def mark_cells(
    scratch: npt.NDArray[np.uint8],
    win: IntArray,
    rays: SweepRays,
    links: FloatArray,
    span_lo: F32Array,
    span_hi: F32Array,
) -> None:
    """Flag (bit 2) the cells of the marking hits and of the link segments; widen the height
    span of each hit's cell by the hit's height."""
    h, w = span_lo.shape
    ix0, iy0, ix1, iy1 = win[0], win[1], win[2], win[3]
    cap = w + h + 3
    bx = np.empty(cap, dtype=np.int64)
    by = np.empty(cap, dtype=np.int64)
    for i in range(links.shape[0]):
        cnt, _ = trace_into(links[i, 0], links[i, 1], links[i, 2], links[i, 3], w, h, bx, by)
        for c in range(cnt):
            cx = bx[c]
            cy = by[c]
            if ix0 <= cx < ix1 and iy0 <= cy < iy1:
                scratch[cy - iy0, cx - ix0] |= 2
    for i in range(rays.set.shape[0]):
        if not rays.mark[i]:
            continue
        cx = int(math.floor(rays.mark_x[i]))
        cy = int(math.floor(rays.mark_y[i]))
        if ix0 <= cx < ix1 and iy0 <= cy < iy1:
            scratch[cy - iy0, cx - ix0] |= 2
            hz = rays.mark_h[i]
            if math.isnan(span_lo[cy, cx]):
                span_lo[cy, cx] = hz
                span_hi[cy, cx] = hz
            else:
                span_lo[cy, cx] = min(span_lo[cy, cx], hz)
                span_hi[cy, cx] = max(span_hi[cy, cx], hz)


@njit(cache=True)
def clear_pieces(
    i: int,
    j: int,
    rays: SweepRays,
    hit_margin: float,
    prot: FloatArray,
    zs: IntArray,
    ze: IntArray,
    ia: FloatArray,
    ib: FloatArray,
) -> int:
    """The clearing pieces of the rays i..j-1 of one set, written to ia/ib; returns their count.

    Each ray clears its stretch [a, b] except near the set's marking hits it flies past (hits
    at s < b - 1 mm): the hits are grouped into zones (hits closer than 2 * hit_margin), and a
    ray loses [first - hit_margin, last + hit_margin] of the hits of each zone it flies past.
    Rays ending at a hit's distance (the same wall at other heights) are not cut.
    """
    n_prot = 0
    if hit_margin > 0.0:
        for r in range(i, j):
            if rays.mark[r]:
                prot[n_prot] = rays.s[r]
                n_prot += 1
    prot[:n_prot].sort()
    nz = 0
    t = 0
    while t < n_prot:
        zs[nz] = t
        t += 1
        while t < n_prot and prot[t] - hit_margin <= prot[t - 1] + hit_margin + 1e-3:
            t += 1
        ze[nz] = t
        nz += 1
    m = 0
    for r in range(i, j):
        a = rays.a[r]
        b = rays.b[r]
        if a > b:
            continue
        kk = np.searchsorted(prot[:n_prot], b - 1e-3)  # the hits this ray flies past
        for z in range(nz):
            if zs[z] >= kk:
                break
            lo = prot[zs[z]] - hit_margin
            hi = prot[min(ze[z], kk) - 1] + hit_margin
            if hi <= a:
                continue
            if lo > a:
                ia[m] = a
                ib[m] = min(lo, b)
                m += 1
            a = hi
            if a > b:
                break
        if a <= b:
            ia[m] = a
            ib[m] = b
            m += 1
    return m


@njit(cache=True)
def clear_set(
    scratch: npt.NDArray[np.uint8],
    win: IntArray,
    i: int,
    j: int,
    k: int,
    rays: SweepRays,
    lines: SetLines,
    head_h: float,
    ia: FloatArray,
    ib: FloatArray,
    m: int,
    span_lo: F32Array,
    span_hi: F32Array,
    bx: IntArray,
    by: IntArray,
) -> None:
    """Flag (bit 1) the cells the merged pieces ia/ib[:m] of set k (rays i..j-1) clear.

    A cell without a recorded obstacle height span is cleared by any piece crossing it. A cell
    with a span [lo, hi] is cleared only by a ray of the set that crosses it at a height inside
    the span: a ray passing above a table top seen earlier says nothing about it, one passing
    where the obstacle was says it is gone.
    """
    h, w = span_lo.shape
    ix0, iy0, ix1, iy1 = win[0], win[1], win[2], win[3]
    ox = lines.ox
    oy = lines.oy
    ux = lines.ux[k]
    uy = lines.uy[k]
    order = np.argsort(ia[:m])
    sa = ia[:m][order]
    sb = ib[:m][order]
    q = 0
    while q < m:
        a = sa[q]
        b = sb[q]
        q += 1
        while q < m and sa[q] <= b:
            b = max(b, sb[q])
            q += 1
        cnt, _ = trace_into(ox + ux * a, oy + uy * a, ox + ux * b, oy + uy * b, w, h, bx, by)
        for c in range(cnt):
            cx = bx[c]
            cy = by[c]
            if not (ix0 <= cx < ix1 and iy0 <= cy < iy1):
                continue
            if scratch[cy - iy0, cx - ix0] & 1:
                continue
            zlo = span_lo[cy, cx]
            if math.isnan(zlo):  # nothing seen here yet: any crossing clears
                scratch[cy - iy0, cx - ix0] |= 1
                continue
            zhi = span_hi[cy, cx]
            s_in, s_out = cell_span(cx, cy, ox, oy, ux, uy)
            for r in range(i, j):
                u0 = max(rays.a[r], s_in)
                u1 = min(rays.b[r], s_out)
                if u1 < u0:
                    continue
                h0 = head_h + u0 * rays.tan[r]
                h1 = head_h + u1 * rays.tan[r]
                if max(h0, h1) >= zlo and min(h0, h1) <= zhi:
                    scratch[cy - iy0, cx - ix0] |= 1
                    break


@njit(cache=True)
def apply_update(
    scratch: npt.NDArray[np.uint8],
    win: IntArray,
    logodds: F32Array,
    span_lo: F32Array,
    span_hi: F32Array,
    lo: LogOddsStep,
    out_win: IntArray,
) -> int:
    """One log-odds step per flagged cell: hit (bit 2) beats free (bit 1). A cell whose
    log-odds fall below the free threshold forgets its span (the obstacle is gone). Writes the
    changed window to ``out_win``; returns the number of cells updated."""
    ix0, iy0, ix1, iy1 = win[0], win[1], win[2], win[3]
    wh, ww = scratch.shape
    total = 0
    tx0 = ix1
    ty0 = iy1
    tx1 = ix0
    ty1 = iy0
    for r in range(wh):
        for c in range(ww):
            f = scratch[r, c]
            if f == 0:
                continue
            gy = r + iy0
            gx = c + ix0
            if f & 2:
                v = logodds[gy, gx] + lo.l_occ
                logodds[gy, gx] = lo.l_max if v > lo.l_max else v
            else:
                v = logodds[gy, gx] + lo.l_free
                v = lo.l_min if v < lo.l_min else v
                logodds[gy, gx] = v
                if v < lo.l_free_thresh:
                    span_lo[gy, gx] = np.nan
                    span_hi[gy, gx] = np.nan
            total += 1
            tx0 = min(tx0, gx)
            ty0 = min(ty0, gy)
            tx1 = max(tx1, gx + 1)
            ty1 = max(ty1, gy + 1)
    if total > 0:
        out_win[0] = tx0
        out_win[1] = ty0
        out_win[2] = tx1
        out_win[3] = ty1
    return total


@njit(cache=True)
def sweep_update(
    logodds: F32Array,
    span_lo: F32Array,
    span_hi: F32Array,
    rays: SweepRays,
    lines: SetLines,
    links: FloatArray,
    head_h: float,
    hit_margin: float,
    lo: LogOddsStep,
    out_win: IntArray,
) -> int:
    """Apply one classified sweep to ``logodds``, each cell updated at most once.

    Marks first (hits and links, widening spans), then each set's clearing, then one log-odds
    step per flagged cell (hit beats free). Writes the changed window (ix0, iy0, ix1, iy1) to
    ``out_win``; returns the number of cells updated.
    """
    h, w = logodds.shape
    out_win[:] = 0
    win = sweep_window(rays, lines, links, w, h)
    if win[2] <= win[0] or win[3] <= win[1]:
        return 0
    scratch = np.zeros((win[3] - win[1], win[2] - win[0]), dtype=np.uint8)
    mark_cells(scratch, win, rays, links, span_lo, span_hi)
    n = rays.set.shape[0]
    max_set = 1
    i = 0
    while i < n:
        j = i
        while j < n and rays.set[j] == rays.set[i]:
            j += 1
        max_set = max(max_set, j - i)
        i = j
    prot = np.empty(max_set, dtype=np.float64)
    zs = np.empty(max_set, dtype=np.int64)
    ze = np.empty(max_set, dtype=np.int64)
    # a ray loses at most one stretch per zone: at most rays x (zones + 1) pieces
    ia = np.empty(max_set * (max_set + 1), dtype=np.float64)
    ib = np.empty(max_set * (max_set + 1), dtype=np.float64)
    cap = w + h + 3
    bx = np.empty(cap, dtype=np.int64)
    by = np.empty(cap, dtype=np.int64)
    i = 0
    while i < n:
        k = rays.set[i]
        j = i
        while j < n and rays.set[j] == k:
            j += 1
        m = clear_pieces(i, j, rays, hit_margin, prot, zs, ze, ia, ib)
        clear_set(scratch, win, i, j, k, rays, lines, head_h, ia, ib, m, span_lo, span_hi, bx, by)
        i = j
    return apply_update(scratch, win, logodds, span_lo, span_hi, lo, out_win)
