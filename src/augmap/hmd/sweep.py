"""The steps of one virtual-LiDAR sweep after casting, as numba kernels.

(Over 800 lines on purpose: the sweep's numba kernels, each step beside the contract its
numpy reference in the tests checks, compiled and read together.)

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
        sh0, sh1: the ray's shadow: the stretch beyond its hit where the ray, had it gone on,
            would have crossed the obstacle band (sh0 > sh1: none). No ray of the set clears
            a cell that meets a shadow: the surface hit hides that part of the cell's band.
        back: the hit is on the back of a face (the ray reached it from inside or behind
            geometry, e.g. through a hole in the mesh): the ray clears nothing.
        hs, hh: horizontal distance and height above the floor of the ray's hit (inf / NaN on
            a miss).
        e0: where the surface of the ray's in-band hit may begin (inf when nowhere nearer): a
            neighbouring ray of the set (the next pitch down or up) crossed that surface's
            plane nearer, at e0, without meeting it there, so the surface's edge lies between
            e0 and the hit. No ray of the set clears [e0, s]: a ray flying over a table top
            or a shelf board before it touches it says nothing about the board beneath.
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
    sh0: FloatArray
    sh1: FloatArray
    back: BoolArray
    hs: FloatArray
    hh: FloatArray
    e0: FloatArray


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
    origin: FloatArray,
    dirs: FloatArray,
    normals: FloatArray,
    back_cos: float,
    vertical_nz: float,
    cosp: FloatArray,
    head_h: float,
    floor: float,
    max_distance: float,
    z_min: float,
    z_max: float,
    clear_above_band: bool,
    clear_on_miss: bool,
    aff: FloatArray,
    rays: SweepRays,
) -> int:
    """Fill ``rays`` (its ``set`` and ``tan`` given) from the first hits; returns the hit count.

    * **Clearing stretch** [a, b]: from the head to the hit's horizontal distance (to
      ``max_distance`` when the hit is farther; nothing on a miss unless ``clear_on_miss``),
      cut to where the ray is at or below the band's top unless ``clear_above_band``. A
      back-face hit (``dirs[i] . normals[tri[i]] > back_cos``) clears nothing.
    * **Mark**: a hit within ``max_distance`` whose height above the floor lies in
      [z_min, z_max] marks its cell (``aff`` (2, 3) maps mesh-frame xy to cell coordinates).
    * **Shadow** [sh0, sh1]: where the ray's continuation beyond its hit lies inside the band,
      clipped to ``max_distance``.
    * **Edge** e0: for an in-band hit (in range or not), the nearest point where a
      neighbouring ray of the set (consecutive indices of one set are consecutive pitches)
      crosses the plane of the hit face more than 1 mm nearer than the hit, having reached
      that point (its own hit no nearer than 1 mm before it). Faces within ``vertical_nz``
      (the sine of the normals' noise) of vertical are walls: every ray of the set meets
      their plane at the hit's distance, so they have no edge within the set.
    """
    n = dist.shape[0]
    hits = 0
    r_tan, r_a, r_b, r_back, r_mark, r_s = rays.tan, rays.a, rays.b, rays.back, rays.mark, rays.s
    r_mx, r_my, r_mh, r_sh0, r_sh1, r_hs, r_hh = (
        rays.mark_x,
        rays.mark_y,
        rays.mark_h,
        rays.sh0,
        rays.sh1,
        rays.hs,
        rays.hh,
    )
    for i in range(n):
        f = tri[i]
        hit = f >= 0
        t = r_tan[i]
        horiz = dist[i] * cosp[i] if hit else math.inf
        back = False
        if hit:
            hits += 1
            dn = (
                dirs[i, 0] * normals[f, 0] + dirs[i, 1] * normals[f, 1] + dirs[i, 2] * normals[f, 2]
            )
            back = dn > back_cos
        a, b = _clear_stretch(
            hit, horiz, t, head_h, max_distance, z_max, clear_above_band, clear_on_miss
        )
        r_a[i] = math.inf if back else a
        r_b[i] = b
        r_back[i] = back
        r_hs[i] = horiz
        s0 = math.inf
        s1 = -math.inf
        hz = math.nan
        mark = False
        if hit:
            hz = points[i, 2] - floor
            s0, s1 = _shadow(horiz, hz, t, z_min, z_max)
            s1 = min(s1, max_distance)
            if s0 >= s1:
                s0 = math.inf
                s1 = -math.inf
            mark = horiz <= max_distance and z_min <= hz <= z_max
        r_hh[i] = hz
        r_sh0[i] = s0
        r_sh1[i] = s1
        r_mark[i] = mark
        if mark:
            r_s[i] = horiz
            r_mh[i] = hz
            x = points[i, 0]
            y = points[i, 1]
            r_mx[i] = aff[0, 0] * x + aff[0, 1] * y + aff[0, 2]
            r_my[i] = aff[1, 0] * x + aff[1, 1] * y + aff[1, 2]
        else:
            r_s[i] = math.inf
            r_mh[i] = math.nan
            r_mx[i] = math.nan
            r_my[i] = math.nan
    r_set, r_e0 = rays.set, rays.e0
    for i in range(n):
        r_e0[i] = math.inf
        if not (z_min <= r_hh[i] <= z_max):  # an in-band hit, in range or not (NaN: a miss)
            continue
        f = tri[i]
        nx = normals[f, 0]
        ny = normals[f, 1]
        nz = normals[f, 2]
        if abs(nz) < vertical_nz:  # a wall: the set's rays meet its plane at the hit's distance
            continue
        # the plane of the hit face: (p - q) . n = 0
        qn = (points[i, 0] - origin[0]) * nx + (points[i, 1] - origin[1]) * ny
        qn += (points[i, 2] - origin[2]) * nz
        e0 = math.inf
        for nb in range(max(0, i - 1), min(n, i + 2), 2):
            if nb == i or r_set[nb] != r_set[i]:
                continue
            dn = dirs[nb, 0] * nx + dirs[nb, 1] * ny + dirs[nb, 2] * nz
            if dn == 0.0:
                continue
            lam = qn / dn
            if lam <= 0.0:
                continue
            e = lam * cosp[nb]
            if e < r_hs[i] - 1e-3 and r_hs[nb] >= e - 1e-3:
                e0 = min(e0, e)
        r_e0[i] = e0
    return hits


@njit(cache=True, inline="always")
def _shadow(horiz: float, hz: float, t: float, z_min: float, z_max: float) -> tuple[float, float]:
    """Horizontal stretch beyond a hit (at ``horiz``, height ``hz``) where the ray's
    continuation (slope ``t``) is inside [z_min, z_max]; (inf, -inf) when nowhere."""
    if t < 0.0:
        if hz <= z_min:
            return math.inf, -math.inf
        return horiz + max(0.0, hz - z_max) / -t, horiz + (hz - z_min) / -t
    if t > 0.0:
        if hz >= z_max:
            return math.inf, -math.inf
        return horiz + max(0.0, z_min - hz) / t, horiz + (z_max - hz) / t
    if z_min <= hz <= z_max:
        return horiz, math.inf
    return math.inf, -math.inf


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
    ir: IntArray,
) -> int:
    """The clearing pieces of the rays i..j-1 of one set, written to ia/ib (and the ray of
    each to ir); returns their count.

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
                ir[m] = r
                m += 1
            a = hi
            if a > b:
                break
        if a <= b:
            ia[m] = a
            ib[m] = b
            ir[m] = r
            m += 1
    return m


@njit(cache=True, inline="always")
def _below(c0: float, c1: float, hi: float) -> tuple[float, float]:
    """{s in [0, hi] : c0 + c1 s < 0} as (lo, hi) (lo >= hi: empty)."""
    if c1 == 0.0:
        return (0.0, hi) if c0 < 0.0 else (math.inf, -math.inf)
    r = -c0 / c1
    return (0.0, min(hi, r)) if c1 > 0.0 else (max(0.0, r), hi)


@njit(cache=True, inline="always")
def _push(lo: FloatArray, hi: FloatArray, n: int, a: float, b: float) -> int:
    """Append [a, b] to the n stretches lo/hi, merged into the last one when they meet (the
    stretches of consecutive rays mostly do); returns the new count."""
    if n > 0 and a <= hi[n - 1] and b >= lo[n - 1]:
        lo[n - 1] = min(lo[n - 1], a)
        hi[n - 1] = max(hi[n - 1], b)
        return n
    lo[n] = a
    hi[n] = b
    return n + 1


@njit(cache=True)
def set_shadows(
    i: int,
    j: int,
    rays: SweepRays,
    head_h: float,
    z_min: float,
    z_max: float,
    max_distance: float,
    shadows: bool,
    qa: FloatArray,
    qb: FloatArray,
) -> int:
    """The stretches of set i..j-1 that no ray of it may clear, as sorted disjoint qa/qb; the
    count (qa/qb hold at least 3 (j - i) + 2 values). The set's rays are in order of pitch.

    * The rays' shadows and the edges of their hit surfaces (see :func:`classify_rays`).
    * Where the band's foot lies below the set's lowest ray, or its top above the set's
      highest ray (the edges of the pitch range or of the gaze cone): nothing of the set looks
      there (the wearer's feet, the floor beyond a downward gaze's top ray).
    * For each back-face hit, the stretch of its ray that likely lies inside a solid: from
      the entry, estimated as the farthest surface that a lower ray of the set hit in front
      of the back face (a front face at or above the band's foot, more than 1 mm nearer: the
      solid's seen near side below the unseen face the ray went through), to the back face.
      With no such surface (only floor below) the ray may have entered anywhere from the head
      on, and its whole stretch is kept.
    """
    n = 0
    if shadows:
        lo, hi = _below(z_min - head_h, -rays.tan[i], min(rays.hs[i], max_distance))
        if lo < hi:
            n = _push(qa, qb, n, lo, hi)
        lo, hi = _below(head_h - z_max, rays.tan[j - 1], min(rays.hs[j - 1], max_distance))
        if lo < hi:
            n = _push(qa, qb, n, lo, hi)
    for r in range(i, j):
        if shadows and rays.sh0[r] < rays.sh1[r]:
            n = _push(qa, qb, n, rays.sh0[r], rays.sh1[r])
        if shadows and rays.e0[r] < min(rays.hs[r], max_distance):
            n = _push(qa, qb, n, rays.e0[r], min(rays.hs[r], max_distance))
        if rays.back[r]:
            end = min(rays.hs[r], max_distance)
            entry = 0.0
            for r2 in range(i, r):
                if rays.back[r2] or not (rays.hh[r2] >= z_min):  # NaN (miss) fails too
                    continue
                if entry < rays.hs[r2] < rays.hs[r] - 1e-3:
                    entry = rays.hs[r2]
            if entry < end:
                n = _push(qa, qb, n, entry, end)
    return union(qa, qb, n)


@njit(cache=True, inline="always")
def union(lo: FloatArray, hi: FloatArray, n: int) -> int:
    """The union of the closed stretches [lo[k], hi[k]] (k < n), in place, as sorted disjoint
    stretches; returns their count. Starts and ends are sorted separately: the k-th smallest
    start never exceeds the k-th smallest end, and a component ends at the k-th end where the
    next start lies beyond it."""
    lo[:n].sort()
    hi[:n].sort()
    m = 0
    i = 0
    while i < n:
        start = lo[i]
        j = i
        while j + 1 < n and lo[j + 1] <= hi[j]:
            j += 1
        lo[m] = start
        hi[m] = hi[j]
        m += 1
        i = j + 1
    return m


@njit(cache=True)
def clear_set(
    scratch: npt.NDArray[np.uint8],
    win: IntArray,
    k: int,
    rays: SweepRays,
    lines: SetLines,
    head_h: float,
    ia: FloatArray,
    ib: FloatArray,
    ir: IntArray,
    m: int,
    qa: FloatArray,
    qb: FloatArray,
    nq: int,
    span_lo: F32Array,
    span_hi: F32Array,
    bx: IntArray,
    by: IntArray,
    sa: FloatArray,
    sb: FloatArray,
) -> None:
    """Flag (bit 1) the cells that the pieces ia/ib[:m] (of rays ir) of set k clear (sa/sb:
    scratch of m values).

    A cell crossed by a piece is cleared unless it meets one of the set's shadows qa/qb[:nq]
    (a surface the set hit hides part of the cell's band). A cell with a recorded obstacle
    height span [lo, hi] is cleared only by a piece that crosses it at a height inside the
    span: a ray passing above a table top seen earlier says nothing about it, one passing
    where the obstacle was says it is gone.
    """
    ox = lines.ox
    oy = lines.oy
    ux = lines.ux[k]
    uy = lines.uy[k]
    n_merged = 0
    for p in range(m):
        n_merged = _push(sa, sb, n_merged, ia[p], ib[p])
    n_merged = union(sa, sb, n_merged)
    z = 0  # the first shadow that may still meet a piece (shadows and pieces are sorted)
    for q in range(n_merged):
        a0 = sa[q]
        b = sb[q]
        # the parts of [a0, b] outside the shadows; only the first and the last cell of a part
        # can reach into a shadow (the cells between lie inside the part)
        while z < nq and qb[z] <= a0:
            z += 1
        zz = z
        a = a0
        while a <= b:
            e = b
            nxt = math.inf
            if zz < nq and qa[zz] <= b:
                e = min(b, qa[zz])
                nxt = qb[zz]
            if a <= e:
                _clear_part(
                    scratch,
                    win,
                    a,
                    e,
                    ox,
                    oy,
                    ux,
                    uy,
                    head_h,
                    rays,
                    ia,
                    ib,
                    ir,
                    m,
                    qa,
                    qb,
                    nq,
                    span_lo,
                    span_hi,
                    bx,
                    by,
                )
            if nxt == math.inf:
                break
            a = max(a, nxt)
            zz += 1


@njit(cache=True)
def _clear_part(
    scratch: npt.NDArray[np.uint8],
    win: IntArray,
    a: float,
    b: float,
    ox: float,
    oy: float,
    ux: float,
    uy: float,
    head_h: float,
    rays: SweepRays,
    ia: FloatArray,
    ib: FloatArray,
    ir: IntArray,
    m: int,
    qa: FloatArray,
    qb: FloatArray,
    nq: int,
    span_lo: F32Array,
    span_hi: F32Array,
    bx: IntArray,
    by: IntArray,
) -> None:
    """Flag the cells of the part [a, b] of a set's line (see :func:`clear_set`)."""
    h, w = span_lo.shape
    ix0, iy0, ix1, iy1 = win[0], win[1], win[2], win[3]
    cnt, _ = trace_into(ox + ux * a, oy + uy * a, ox + ux * b, oy + uy * b, w, h, bx, by)
    for c in range(cnt):
        cx = bx[c]
        cy = by[c]
        if not (ix0 <= cx < ix1 and iy0 <= cy < iy1):
            continue
        if scratch[cy - iy0, cx - ix0] & 1:
            continue
        zlo = span_lo[cy, cx]
        ends = c == 0 or c == cnt - 1
        if not (ends and nq > 0) and math.isnan(zlo):  # nothing seen here yet: any crossing
            scratch[cy - iy0, cx - ix0] |= 1
            continue
        s_in, s_out = cell_span(cx, cy, ox, oy, ux, uy)
        if ends and nq > 0:
            z = np.searchsorted(qb[:nq], s_in, side="right")
            if z < nq and qa[z] < s_out:
                continue  # in a shadow
        if math.isnan(zlo):
            scratch[cy - iy0, cx - ix0] |= 1
            continue
        zhi = span_hi[cy, cx]
        for p in range(m):
            u0 = max(ia[p], s_in)
            u1 = min(ib[p], s_out)
            if u1 < u0:
                continue
            t = rays.tan[ir[p]]
            h0 = head_h + u0 * t
            h1 = head_h + u1 * t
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
    z_min: float,
    z_max: float,
    max_distance: float,
    shadows: bool,
    lo: LogOddsStep,
    out_win: IntArray,
) -> int:
    """Apply one classified sweep to ``logodds``, each cell updated at most once.

    Marks first (hits and links, widening spans), then each set's clearing (its rays' pieces,
    outside its shadows, under the height-span rule), then one log-odds step per flagged cell
    (hit beats free). Writes the changed window (ix0, iy0, ix1, iy1) to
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
    ir = np.empty(max_set * (max_set + 1), dtype=np.int64)
    sa = np.empty(max_set * (max_set + 1), dtype=np.float64)
    sb = np.empty(max_set * (max_set + 1), dtype=np.float64)
    qa = np.empty(3 * max_set + 2, dtype=np.float64)
    qb = np.empty(3 * max_set + 2, dtype=np.float64)
    cap = w + h + 3
    bx = np.empty(cap, dtype=np.int64)
    by = np.empty(cap, dtype=np.int64)
    i = 0
    while i < n:
        k = rays.set[i]
        j = i
        while j < n and rays.set[j] == k:
            j += 1
        m = clear_pieces(i, j, rays, hit_margin, prot, zs, ze, ia, ib, ir)
        nq = set_shadows(i, j, rays, head_h, z_min, z_max, max_distance, shadows, qa, qb)
        clear_set(
            scratch,
            win,
            k,
            rays,
            lines,
            head_h,
            ia,
            ib,
            ir,
            m,
            qa,
            qb,
            nq,
            span_lo,
            span_hi,
            bx,
            by,
            sa,
            sb,
        )
        i = j
    return apply_update(scratch, win, logodds, span_lo, span_hi, lo, out_win)
