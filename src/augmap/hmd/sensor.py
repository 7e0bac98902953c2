"""The virtual 3D LiDAR: a headset mesh seen from the wearer's head, projected to a 2D layer.

This is Algorithm 1 of the collaborative human-augmented SLAM paper. Rays leave the head in
*sets*: set k is rotated by ``yaw_k`` about the vertical through the head (relative to the
wearer's heading); ray j of a set is tilted by ``pitch_j`` (up positive). Each ray is cast into
the mesh; on a hit q at horizontal distance d <= ``max_distance``:

* q's height above the floor inside the band [z_min, z_max] marks q's cell occupied;
* the cells along the ray's horizontal projection up to q are cleared, *whether or not* q is in
  the band (a floor hit where a chair used to stand must clear the chair's ghost).

Clearing does stop where the ray climbs above the band's top (``clear_above_band=False``, the
default): a ray passing over a table at 2 m height says nothing about the table, and letting it
clear would erase table tops seen from the other side of the room. A hit beyond ``max_distance``
clears up to ``max_distance``; a miss (a hole in the mesh) clears nothing unless
``clear_on_miss``.

Each sweep updates a cell at most once, and a cell both hit and crossed in the same sweep counts
as hit (octomap's rule), so the log-odds do not depend on how many rays of one sweep cross a cell.

With ``heading_cone`` set, only rays within that cone about the wearer's gaze are cast
(auto-mapping: what the wearer looks at enters the map). :func:`full_projection` is the other
mode: every triangle's part inside the band is rasterised at once, as octomap_server's projected
map, and cells where only geometry below the band (the floor) lies are free.

Frames: the mesh (and the head pose given with it) may be in the headset's own world frame; a
``frame_to_map`` transform (rotation about z + translation, from :mod:`augmap.hmd.alignment`)
places the 2D result on the robot map's :class:`~augmap.grid.spec.GridSpec`. Heights are measured
in the mesh frame, above its floor.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import trimesh
from numba import njit

from augmap.errors import InputError
from augmap.grid.occupancy import LogOddsParams, OccupancyLayer, logit
from augmap.grid.raytrace import trace_into
from augmap.grid.spec import GridSpec, Window, embed
from augmap.hmd.alignment import HmdAlignment
from augmap.hmd.mesh import RayEngine, estimate_floor_z

FloatArray = npt.NDArray[np.float64]
Int8Array = npt.NDArray[np.int8]

#: Default log-odds model of the headset layer. The mesh is already a fused surface (the headset
#: integrated many depth frames into it), and a sweep updates each cell once, so one sweep is
#: strong evidence: a single sweep makes a cell occupied (p 0.9) or free (p 0.24) in the trinary
#: export, and four contrary sweeps overturn a saturated cell (a moved chair). Hits weigh more
#: than misses (log-odds 2.2 vs -1.15): on the copyroom scan this keeps the cells wrongly cleared
#: at surface edges to about 2 % of the in-band cells.
HMD_LOGODDS = LogOddsParams(p_hit=0.9, p_miss=0.24, p_min=0.12, p_max=0.97)


def _angles(lo: float, hi: float, step: float, full_circle_ok: bool) -> FloatArray:
    span = hi - lo
    if full_circle_ok and span >= 2.0 * math.pi - 1e-9:
        n = round(2.0 * math.pi / step)
        return lo + step * np.arange(n, dtype=np.float64)
    n = math.floor(span / step + 1e-9) + 1
    return lo + step * np.arange(n, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class HmdSensorConfig:
    """Parameters of the virtual 3D LiDAR (angles in radians, distances in metres).

    Attributes:
        yaw_min, yaw_max, yaw_step: yaw of the ray sets about the vertical, relative to the
            wearer's heading. A full circle ([-pi, pi]) gives round(2 pi / step) sets.
        pitch_min, pitch_max, pitch_step: elevation of the rays in each set (up positive),
            both ends included. The defaults give 360 x 90 rays.
        max_distance: maximum *horizontal* distance of a hit that is used.
        z_min, z_max: the obstacle band, heights above the floor.
        floor_z: the floor's height in the mesh frame; None = estimate it from the mesh
            (the dominant up-facing surface).
        heading_cone: full apex angle of the gaze cone; only rays inside it are cast.
            None casts every ray (a full sweep).
        clear_above_band: let the parts of rays above z_max clear cells too (the paper's
            literal rule; see the module docstring for why it is off).
        clear_on_miss: rays that leave the mesh clear up to max_distance.
        link_distance: neighbouring rays (next pitch, next yaw set) whose in-band hits lie
            closer than this (m) also mark the cells between the two hits: the sweep's samples
            are joined into surface strips, as a depth camera's pixels are, so sparse rays on a
            far wall or a table top seen at a grazing angle leave no cleared holes in it.
            0 disables.
        hit_margin: a ray that flies over an in-band hit of another ray of its set does not
            clear within this horizontal distance (m) of that hit: the surface hit (a table top
            seen from above) likely goes on a little beyond the last ray that touched it.
        params: the log-odds sensor model of the layer.
    """

    yaw_min: float = -math.pi
    yaw_max: float = math.pi
    yaw_step: float = math.radians(1.0)
    pitch_min: float = math.radians(-60.0)
    pitch_max: float = math.radians(29.0)
    pitch_step: float = math.radians(1.0)
    max_distance: float = 5.0
    z_min: float = 0.05
    z_max: float = 1.8
    floor_z: float | None = None
    heading_cone: float | None = None
    clear_above_band: bool = False
    clear_on_miss: bool = False
    link_distance: float = 0.25
    hit_margin: float = 0.1
    params: LogOddsParams = field(default_factory=lambda: HMD_LOGODDS)

    def __post_init__(self) -> None:
        for name in ("yaw_min", "yaw_max", "pitch_min", "pitch_max", "z_min", "z_max"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise InputError(f"HmdSensorConfig.{name} must be finite, got {v!r}")
        if not (math.isfinite(self.link_distance) and self.link_distance >= 0):
            raise InputError(
                f"HmdSensorConfig.link_distance must be >= 0, got {self.link_distance!r}"
            )
        if not (math.isfinite(self.hit_margin) and self.hit_margin >= 0):
            raise InputError(f"HmdSensorConfig.hit_margin must be >= 0, got {self.hit_margin!r}")
        for name in ("yaw_step", "pitch_step", "max_distance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"HmdSensorConfig.{name} must be > 0, got {v!r}")
        if self.yaw_max < self.yaw_min:
            raise InputError(f"yaw_max {self.yaw_max} < yaw_min {self.yaw_min}")
        if self.yaw_max - self.yaw_min > 2 * math.pi + 1e-9:
            raise InputError(f"yaw range {self.yaw_max - self.yaw_min:.4f} rad exceeds 2 pi")
        if self.pitch_max < self.pitch_min:
            raise InputError(f"pitch_max {self.pitch_max} < pitch_min {self.pitch_min}")
        if self.pitch_min < -math.pi / 2 - 1e-9 or self.pitch_max > math.pi / 2 + 1e-9:
            raise InputError(
                f"pitch range must lie in [-pi/2, pi/2], got [{self.pitch_min}, {self.pitch_max}]"
            )
        if self.z_max <= self.z_min:
            raise InputError(f"band z_max {self.z_max} must be above z_min {self.z_min}")
        if self.floor_z is not None and not math.isfinite(self.floor_z):
            raise InputError(f"floor_z must be finite or None, got {self.floor_z!r}")
        if self.heading_cone is not None and not (0 < self.heading_cone <= 2 * math.pi):
            raise InputError(f"heading_cone must be in (0, 2 pi], got {self.heading_cone!r}")

    def yaws(self) -> FloatArray:
        """Yaw offsets of the ray sets (rad, relative to the heading)."""
        return _angles(self.yaw_min, self.yaw_max, self.yaw_step, True)

    def pitches(self) -> FloatArray:
        """Pitch of the rays within a set (rad, up positive)."""
        return _angles(self.pitch_min, self.pitch_max, self.pitch_step, False)

    @property
    def ray_count(self) -> int:
        return len(self.yaws()) * len(self.pitches())


# ------------------------------------------------------------------------------------------------
# numba kernels


@njit(cache=True, inline="always")
def _cell_span(cx: int, cy: int, ox: float, oy: float, ux: float, uy: float) -> tuple[float, float]:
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
def _sweep_update(
    logodds: npt.NDArray[np.float32],
    span_lo: npt.NDArray[np.float32],
    span_hi: npt.NDArray[np.float32],
    ox: float,
    oy: float,
    head_h: float,
    set_ux: npt.NDArray[np.float64],
    set_uy: npt.NDArray[np.float64],
    ray_set: npt.NDArray[np.int64],
    ray_tan: npt.NDArray[np.float64],
    ray_a: npt.NDArray[np.float64],
    ray_b: npt.NDArray[np.float64],
    ray_s: npt.NDArray[np.float64],
    hit_margin: float,
    ray_mark: npt.NDArray[np.bool_],
    mark_x: npt.NDArray[np.float64],
    mark_y: npt.NDArray[np.float64],
    mark_h: npt.NDArray[np.float64],
    links: npt.NDArray[np.float64],
    l_free: float,
    l_occ: float,
    l_min: float,
    l_max: float,
    l_free_thresh: float,
    out_win: npt.NDArray[np.int64],
) -> int:
    """One sweep of rays into ``logodds`` (cell coordinates), each cell updated at most once.

    Rays are grouped by set (``ray_set`` non-decreasing); the rays of set k share the horizontal
    direction (set_ux[k], set_uy[k]) in cells per metre. Ray i clears its projection from
    ``ray_a[i]`` to ``ray_b[i]`` metres (none when a > b) and, if ``ray_mark[i]``, marks the cell
    holding (mark_x[i], mark_y[i]). The intervals of a set are merged, so a set costs one
    traversal. A cell with a recorded obstacle height span [span_lo, span_hi] (NaN: none) is
    cleared only by a ray that crosses it at a height inside that span: a ray passing above a
    table top seen earlier says nothing about it, one passing where the obstacle was says it is
    gone. Hit beats free within the sweep. Writes the changed window (ix0, iy0, ix1, iy1) to
    ``out_win``; returns the number of cells updated. ``links`` (L, 4) are segments
    (x0, y0, x1, y1) between neighbouring in-band hits whose cells are all marked. Marks widen
    their cell's span by the hit height ``mark_h``; a cell whose log-odds fall below
    ``l_free_thresh`` forgets its span (the obstacle is gone).
    """
    h, w = logodds.shape
    n = ray_set.shape[0]
    out_win[0] = 0
    out_win[1] = 0
    out_win[2] = 0
    out_win[3] = 0
    gx0 = ox
    gx1 = ox
    gy0 = oy
    gy1 = oy
    for i in range(n):
        if ray_a[i] <= ray_b[i]:
            k = ray_set[i]
            ex = ox + set_ux[k] * ray_b[i]
            ey = oy + set_uy[k] * ray_b[i]
            gx0 = min(gx0, ex)
            gx1 = max(gx1, ex)
            gy0 = min(gy0, ey)
            gy1 = max(gy1, ey)
        if ray_mark[i]:
            gx0 = min(gx0, mark_x[i])
            gx1 = max(gx1, mark_x[i])
            gy0 = min(gy0, mark_y[i])
            gy1 = max(gy1, mark_y[i])
    for i in range(links.shape[0]):
        gx0 = min(gx0, links[i, 0], links[i, 2])
        gx1 = max(gx1, links[i, 0], links[i, 2])
        gy0 = min(gy0, links[i, 1], links[i, 3])
        gy1 = max(gy1, links[i, 1], links[i, 3])
    ix0 = max(0, int(math.floor(gx0)))
    iy0 = max(0, int(math.floor(gy0)))
    ix1 = min(w, int(math.floor(gx1)) + 1)
    iy1 = min(h, int(math.floor(gy1)) + 1)
    if ix1 <= ix0 or iy1 <= iy0:
        return 0
    ww = ix1 - ix0
    wh = iy1 - iy0
    scratch = np.zeros((wh, ww), dtype=np.uint8)
    cap = w + h + 3
    bx = np.empty(cap, dtype=np.int64)
    by = np.empty(cap, dtype=np.int64)
    # Scratch for one set: hit distances, zones and clear pieces (at most rays x (zones + 1)).
    max_set = 1
    i = 0
    while i < n:
        j = i
        while j < n and ray_set[j] == ray_set[i]:
            j += 1
        max_set = max(max_set, j - i)
        i = j
    prot = np.empty(max_set, dtype=np.float64)
    zs = np.empty(max_set, dtype=np.int64)
    ze = np.empty(max_set, dtype=np.int64)
    ia = np.empty(max_set * (max_set + 1), dtype=np.float64)
    ib = np.empty(max_set * (max_set + 1), dtype=np.float64)
    for i in range(links.shape[0]):
        cnt, _ = trace_into(links[i, 0], links[i, 1], links[i, 2], links[i, 3], w, h, bx, by)
        for c in range(cnt):
            cx = bx[c]
            cy = by[c]
            if ix0 <= cx < ix1 and iy0 <= cy < iy1:
                scratch[cy - iy0, cx - ix0] |= 2
    i = 0
    while i < n:
        k = ray_set[i]
        ux = set_ux[k]
        uy = set_uy[k]
        j = i
        n_prot = 0
        while j < n and ray_set[j] == k:
            if ray_mark[j]:
                cx = int(math.floor(mark_x[j]))
                cy = int(math.floor(mark_y[j]))
                if ix0 <= cx < ix1 and iy0 <= cy < iy1:
                    scratch[cy - iy0, cx - ix0] |= 2
                    hz = mark_h[j]
                    if math.isnan(span_lo[cy, cx]):
                        span_lo[cy, cx] = hz
                        span_hi[cy, cx] = hz
                    else:
                        span_lo[cy, cx] = min(span_lo[cy, cx], hz)
                        span_hi[cy, cx] = max(span_hi[cy, cx], hz)
                n_prot += 1
            j += 1
        # Protected stretches around this set's in-band hits: a ray that flies past a hit does
        # not clear within hit_margin of it (the surface it flies over likely goes on a little).
        # Rays ending at the hit's distance (the same wall, other heights) are not cut.
        if hit_margin <= 0.0:
            n_prot = 0
        p = 0
        for r in range(i, j):
            if ray_mark[r] and p < n_prot:
                prot[p] = ray_s[r]
                p += 1
        prot[:n_prot].sort()
        # Merge the protected stretches into zones; zone z covers hits [zs[z], ze[z]).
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
            a = ray_a[r]
            b = ray_b[r]
            if a > b:
                continue
            # hits this ray flies past: prot[0:kk]
            kk = np.searchsorted(prot[:n_prot], b - 1e-3)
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
                s_in, s_out = _cell_span(cx, cy, ox, oy, ux, uy)
                for r in range(i, j):
                    u0 = max(ray_a[r], s_in)
                    u1 = min(ray_b[r], s_out)
                    if u1 < u0:
                        continue
                    h0 = head_h + u0 * ray_tan[r]
                    h1 = head_h + u1 * ray_tan[r]
                    if max(h0, h1) >= zlo and min(h0, h1) <= zhi:
                        scratch[cy - iy0, cx - ix0] |= 1
                        break
        i = j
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
                v = logodds[gy, gx] + l_occ
                logodds[gy, gx] = l_max if v > l_max else v
            else:
                v = logodds[gy, gx] + l_free
                v = l_min if v < l_min else v
                logodds[gy, gx] = v
                if v < l_free_thresh:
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
def _prepare_rays(
    dist: npt.NDArray[np.float64],
    points: npt.NDArray[np.float64],
    tri: npt.NDArray[np.int64],
    cosp: npt.NDArray[np.float64],
    tanp: npt.NDArray[np.float64],
    head_h: float,
    floor: float,
    max_distance: float,
    z_min: float,
    z_max: float,
    clear_above_band: bool,
    clear_on_miss: bool,
    aff: npt.NDArray[np.float64],
    ray_a: npt.NDArray[np.float64],
    ray_b: npt.NDArray[np.float64],
    ray_s: npt.NDArray[np.float64],
    mark: npt.NDArray[np.bool_],
    mark_g: npt.NDArray[np.float64],
    mark_h: npt.NDArray[np.float64],
) -> int:
    """Per-ray clearing interval, mark flag and mark cell coordinates from first hits.

    ``aff`` (2, 3) maps mesh-frame xy to cell coordinates. Returns the number of hits.
    """
    n = dist.shape[0]
    hits = 0
    for i in range(n):
        hit = tri[i] >= 0
        horiz = dist[i] * cosp[i] if hit else math.inf
        if hit:
            hits += 1
        end = min(horiz, max_distance)
        a = 0.0
        b = end
        if not (hit or clear_on_miss):
            a = math.inf
        elif not clear_above_band:
            t = tanp[i]
            if head_h <= z_max:
                if t > 0.0:
                    b = min(b, (z_max - head_h) / t)
            elif t < 0.0:
                a = max(a, (z_max - head_h) / t)
            else:
                a = math.inf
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


@njit(cache=True)
def _link_segments(
    grid: npt.NDArray[np.int64],
    points: npt.NDArray[np.float64],
    mark_g: npt.NDArray[np.float64],
    link_distance: float,
    wrap: bool,
) -> npt.NDArray[np.float64]:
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


@njit(cache=True, inline="always")
def _clip_poly(
    px: npt.NDArray[np.float64],
    py: npt.NDArray[np.float64],
    pz: npt.NDArray[np.float64],
    n: int,
    level: float,
    keep_below: bool,
    qx: npt.NDArray[np.float64],
    qy: npt.NDArray[np.float64],
    qz: npt.NDArray[np.float64],
) -> int:
    """Sutherland-Hodgman clip of polygon p (n vertices) against z <= level (or z >= level)."""
    m = 0
    for i in range(n):
        j = (i + 1) % n
        zi = pz[i]
        zj = pz[j]
        ini = zi <= level if keep_below else zi >= level
        inj = zj <= level if keep_below else zj >= level
        if ini:
            qx[m] = px[i]
            qy[m] = py[i]
            qz[m] = zi
            m += 1
        if ini != inj:
            t = (level - zi) / (zj - zi)
            qx[m] = px[i] + t * (px[j] - px[i])
            qy[m] = py[i] + t * (py[j] - py[i])
            qz[m] = level
            m += 1
    return m


@njit(cache=True, inline="always")
def _fill_convex(
    out: npt.NDArray[np.uint8], qx: npt.NDArray[np.float64], qy: npt.NDArray[np.float64], m: int
) -> None:
    """Set every cell a convex polygon (cell coordinates) touches, degenerate ones included."""
    h, w = out.shape
    ymin = qy[0]
    ymax = qy[0]
    for i in range(1, m):
        ymin = min(ymin, qy[i])
        ymax = max(ymax, qy[i])
    r0 = max(0, int(math.floor(ymin)))
    r1 = min(h - 1, int(math.floor(ymax)))
    for r in range(r0, r1 + 1):
        s0 = max(float(r), ymin)
        s1 = min(float(r + 1), ymax)
        if s1 < s0:
            continue
        xmin = math.inf
        xmax = -math.inf
        for i in range(m):
            j = (i + 1) % m
            ya = qy[i]
            yb = qy[j]
            xa = qx[i]
            xb = qx[j]
            lo = min(ya, yb)
            hi = max(ya, yb)
            if hi < s0 or lo > s1:
                continue
            if hi == lo:
                xmin = min(xmin, xa, xb)
                xmax = max(xmax, xa, xb)
                continue
            ca = max(lo, s0)
            cb = min(hi, s1)
            xa2 = xa + (ca - ya) * (xb - xa) / (yb - ya)
            xb2 = xa + (cb - ya) * (xb - xa) / (yb - ya)
            xmin = min(xmin, xa2, xb2)
            xmax = max(xmax, xa2, xb2)
        if xmin > xmax:
            continue
        c0 = max(0, int(math.floor(xmin)))
        c1 = min(w - 1, int(math.floor(xmax)))
        for c in range(c0, c1 + 1):
            out[r, c] = 1


@njit(cache=True)
def _rasterise_band(
    gx: npt.NDArray[np.float64],
    gy: npt.NDArray[np.float64],
    hz: npt.NDArray[np.float64],
    faces: npt.NDArray[np.int64],
    z_lo: float,
    z_hi: float,
    occ: npt.NDArray[np.uint8],
    below: npt.NDArray[np.uint8],
) -> None:
    """Rasterise each triangle's part with z_lo <= hz <= z_hi into ``occ`` and its part with
    hz < z_lo into ``below`` (vertex coordinates already in cells, heights above the floor)."""
    px = np.empty(3)
    py = np.empty(3)
    pz = np.empty(3)
    ax = np.empty(8)
    ay = np.empty(8)
    az = np.empty(8)
    bx = np.empty(8)
    by = np.empty(8)
    bz = np.empty(8)
    h, w = occ.shape
    for f in range(faces.shape[0]):
        zmin = math.inf
        zmax = -math.inf
        xmin = math.inf
        xmax = -math.inf
        ymin = math.inf
        ymax = -math.inf
        for k in range(3):
            v = faces[f, k]
            px[k] = gx[v]
            py[k] = gy[v]
            pz[k] = hz[v]
            zmin = min(zmin, pz[k])
            zmax = max(zmax, pz[k])
            xmin = min(xmin, px[k])
            xmax = max(xmax, px[k])
            ymin = min(ymin, py[k])
            ymax = max(ymax, py[k])
        if xmax < 0 or ymax < 0 or xmin >= w or ymin >= h:
            continue
        if zmax >= z_lo and zmin <= z_hi:
            m = _clip_poly(px, py, pz, 3, z_lo, False, ax, ay, az)
            if m > 0:
                m = _clip_poly(ax, ay, az, m, z_hi, True, bx, by, bz)
                if m > 0:
                    _fill_convex(occ, bx, by, m)
        if zmin < z_lo:
            m = _clip_poly(px, py, pz, 3, z_lo, True, ax, ay, az)
            if m > 0:
                _fill_convex(below, ax, ay, m)


# ------------------------------------------------------------------------------------------------
# frames


def check_vertical_transform(
    frame_to_map: npt.ArrayLike | None, where: str = "frame_to_map"
) -> FloatArray:
    """A 4x4 mesh-frame -> map transform that keeps +z vertical (rotation about z + translation)."""
    if frame_to_map is None:
        return np.eye(4)
    t = np.asarray(frame_to_map, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise InputError(f"{where} must be a finite 4x4 matrix, got shape {t.shape}")
    r = t[:3, :3]
    if not (np.allclose(r.T @ r, np.eye(3), atol=1e-6) and abs(r[2, 2] - 1.0) < 1e-6):
        raise InputError(f"{where} must be a rotation about z plus a translation (gravity kept)")
    return t


def head_heading(head_pose: npt.ArrayLike) -> tuple[FloatArray, FloatArray, float]:
    """(position (3,), gaze unit vector (3,), heading yaw) of a 4x4 head pose (x forward, z up).

    When the gaze is vertical the heading comes from the head's up axis (the top of the head
    points where the wearer faces when looking down).
    """
    m = np.asarray(head_pose, dtype=np.float64)
    p = m[:3, 3].copy()
    fwd = m[:3, 0] / max(float(np.linalg.norm(m[:3, 0])), 1e-12)
    if math.hypot(fwd[0], fwd[1]) > 1e-6:
        yaw = math.atan2(fwd[1], fwd[0])
    else:
        up = m[:3, 2] * (-1.0 if fwd[2] > 0 else 1.0)
        yaw = math.atan2(up[1], up[0]) if math.hypot(up[0], up[1]) > 1e-9 else 0.0
    return p, fwd, yaw


#: Head frame (x forward, y left, z up) expressed in a camera optical frame (z forward, x right,
#: y down): T_cam_head, so T_world_head = T_world_cam @ OPTICAL_TO_HEAD.
OPTICAL_TO_HEAD = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def optical_to_head(poses: npt.ArrayLike) -> FloatArray:
    """Camera-optical poses (..., 4, 4) (z forward, y down) -> head poses (x forward, z up)."""
    return np.asarray(np.asarray(poses, dtype=np.float64) @ OPTICAL_TO_HEAD, dtype=np.float64)


# ------------------------------------------------------------------------------------------------
# the sensor


@dataclass(frozen=True, slots=True)
class SweepStats:
    """What one :meth:`VirtualLidar.observe` did."""

    rays: int
    hits: int
    marked: int
    cells: int
    window: Window


class VirtualLidar:
    """The headset layer on the robot map's spec, updated by sweeps of virtual rays.

    Example::

        lidar = VirtualLidar(robot_map_spec, HmdSensorConfig(heading_cone=math.radians(60)))
        window = lidar.observe(make_engine(mesh), head_pose_in_map)
        data = lidar.layer_int8()
    """

    def __init__(
        self,
        spec: GridSpec,
        config: HmdSensorConfig | None = None,
        layer: OccupancyLayer | None = None,
    ) -> None:
        self.config = config or HmdSensorConfig()
        if layer is not None and layer.spec != spec:
            raise InputError("layer spec differs from the sensor's spec")
        self.layer = layer or OccupancyLayer(spec, self.config.params)
        self._yaws = self.config.yaws()
        self._pitches = self.config.pitches()
        yy, pp = np.meshgrid(self._yaws, self._pitches, indexing="ij")
        self._ray_yaw = yy.reshape(-1)
        self._ray_pitch = pp.reshape(-1)
        self._ray_set = np.repeat(np.arange(len(self._yaws), dtype=np.int64), len(self._pitches))
        self._tan_pitch = np.tan(self._ray_pitch)
        self._cos_pitch = np.cos(self._ray_pitch)
        cp = self._cos_pitch
        self._base = np.stack(
            [cp * np.cos(self._ray_yaw), cp * np.sin(self._ray_yaw), np.sin(self._ray_pitch)],
            axis=1,
        )
        self._floor_cache: dict[int, float] = {}
        self.last: SweepStats | None = None
        # Height span (above the floor, m) of the hits that marked each cell; NaN = none.
        self.span_lo = np.full(spec.shape, np.nan, dtype=np.float32)
        self.span_hi = np.full(spec.shape, np.nan, dtype=np.float32)

    @property
    def spec(self) -> GridSpec:
        return self.layer.spec

    def reset(self) -> None:
        """Forget everything (all cells back to unknown)."""
        self.layer.logodds[:] = 0.0
        self.span_lo[:] = np.nan
        self.span_hi[:] = np.nan

    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        """Re-home the layer on a larger spec (from :meth:`GridSpec.grow`)."""
        self.layer.grow_to(spec, offset)
        self.span_lo = embed(self.span_lo, offset, spec.shape, np.nan)  # type: ignore[assignment]
        self.span_hi = embed(self.span_hi, offset, spec.shape, np.nan)  # type: ignore[assignment]

    def floor_for(self, mesh: trimesh.Trimesh, floor_z: float | None = None) -> float:
        """The floor height used for ``mesh``: the argument, the config, or the estimate."""
        if floor_z is not None:
            return float(floor_z)
        if self.config.floor_z is not None:
            return float(self.config.floor_z)
        key = id(mesh)
        if key not in self._floor_cache:
            self._floor_cache[key] = estimate_floor_z(mesh)
        return self._floor_cache[key]

    def rays(
        self, head_pose: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int64]]:
        """(origin (3,), unit directions (N, 3), ray indices) cast from a head pose.

        Ray indices refer to the full (yaw set x pitch) grid, so cone-gated sweeps keep the set
        structure. Frames: the head pose's.
        """
        p, fwd, yaw = head_heading(head_pose)
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # row vectors: d @ rot
        d = self._base @ rot
        idx = np.arange(len(d), dtype=np.int64)
        cone = self.config.heading_cone
        if cone is not None and cone < 2 * math.pi:
            keep = d @ fwd >= math.cos(cone / 2.0)
            d = d[keep]
            idx = idx[keep]
        return p, d, idx

    def observe(
        self,
        engine: RayEngine,
        head_pose: npt.ArrayLike,
        frame_to_map: npt.ArrayLike | None = None,
        floor_z: float | None = None,
    ) -> Window:
        """Cast one sweep from ``head_pose`` and update the layer.

        Args:
            engine: ray engine on the mesh.
            head_pose: 4x4 head pose (x forward, y left, z up) in the mesh's frame.
            frame_to_map: mesh frame -> map frame (rotation about z + translation); None when the
                mesh is already in the map frame.
            floor_z: floor height in the mesh frame (overrides the config and the estimate).
        Returns:
            The window of cells that changed (empty when nothing did).
        """
        cfg = self.config
        t = check_vertical_transform(frame_to_map)
        head = np.asarray(head_pose, dtype=np.float64)
        if head.shape != (4, 4) or not np.isfinite(head).all():
            raise InputError(f"head pose must be a finite 4x4 matrix, got shape {head.shape}")
        floor = self.floor_for(engine.mesh, floor_z)
        p, d, idx = self.rays(head)
        if len(d) == 0:
            self.last = SweepStats(0, 0, 0, 0, Window(0, 0, 0, 0))
            return self.last.window
        hits = engine.intersect(p, d)
        head_h = p[2] - floor
        spec = self.spec
        # mesh-frame xy -> map xy -> cell coordinates, as one 2x3 affine
        co, so = math.cos(spec.origin[2]), math.sin(spec.origin[2])
        to_grid = np.array([[co, so], [-so, co]]) / spec.resolution
        aff = np.empty((2, 3))
        aff[:, :2] = to_grid @ t[:2, :2]
        aff[:, 2] = to_grid @ (t[:2, 3] - np.asarray(spec.origin[:2]))
        n = len(d)
        a = np.empty(n)
        b = np.empty(n)
        ray_s = np.empty(n)
        mark = np.empty(n, dtype=np.bool_)
        mark_xy = np.empty((n, 2))
        mark_h = np.empty(n)
        tanp = np.ascontiguousarray(self._tan_pitch[idx])
        n_hits = _prepare_rays(
            np.ascontiguousarray(hits.distance, dtype=np.float64),
            np.ascontiguousarray(hits.points, dtype=np.float64),
            np.ascontiguousarray(hits.triangle, dtype=np.int64),
            np.ascontiguousarray(self._cos_pitch[idx]),
            tanp,
            float(head_h),
            float(floor),
            float(cfg.max_distance),
            float(cfg.z_min),
            float(cfg.z_max),
            bool(cfg.clear_above_band),
            bool(cfg.clear_on_miss),
            aff,
            a,
            b,
            ray_s,
            mark,
            mark_xy,
            mark_h,
        )
        og = aff[:, :2] @ p[:2] + aff[:, 2]
        set_yaw = self._yaws + head_heading(head)[2] + math.atan2(t[1, 0], t[0, 0]) - spec.origin[2]
        inv_res = 1.0 / spec.resolution
        set_ux = np.cos(set_yaw) * inv_res
        set_uy = np.sin(set_yaw) * inv_res
        ray_set = np.ascontiguousarray(self._ray_set[idx])
        links = self._links(idx, mark, hits.points, mark_xy)
        out = np.zeros(4, dtype=np.int64)
        p_ = cfg.params
        n_cells = _sweep_update(
            self.layer.logodds,
            self.span_lo,
            self.span_hi,
            float(og[0]),
            float(og[1]),
            float(head_h),
            set_ux,
            set_uy,
            ray_set,
            tanp,
            a,
            b,
            ray_s,
            float(cfg.hit_margin),
            mark,
            np.ascontiguousarray(mark_xy[:, 0]),
            np.ascontiguousarray(mark_xy[:, 1]),
            mark_h,
            links,
            p_.l_free,
            p_.l_occ,
            p_.l_min,
            p_.l_max,
            float(logit(p_.free_thresh)),
            out,
        )
        win = Window(int(out[0]), int(out[1]), int(out[2]), int(out[3]))
        self.last = SweepStats(len(d), int(n_hits), int(mark.sum()), int(n_cells), win)
        return win

    def _links(
        self,
        idx: npt.NDArray[np.int64],
        mark: npt.NDArray[np.bool_],
        points: FloatArray,
        mark_g: FloatArray,
    ) -> FloatArray:
        """Segments (L, 4) in cell coordinates joining in-band hits of neighbouring rays.

        Neighbours are the next pitch in a set and the same pitch in the next set (wrapping
        around a full circle); a pair is joined when its hits lie within ``link_distance``.
        """
        ld = self.config.link_distance
        ns, npch = len(self._yaws), len(self._pitches)
        if ld <= 0 or not mark.any():
            return np.zeros((0, 4))
        full = np.full(ns * npch, -1, dtype=np.int64)
        full[idx[mark]] = np.flatnonzero(mark)
        wrap = self._yaws[-1] + self.config.yaw_step - self._yaws[0] >= 2 * math.pi - 1e-9
        return _link_segments(
            full.reshape(ns, npch),
            np.ascontiguousarray(points),
            np.ascontiguousarray(mark_g),
            float(ld),
            bool(wrap),
        )

    def layer_int8(self) -> Int8Array:
        """ROS int8 values (-1 unknown, 0..100 probability) of the layer."""
        return self.layer.to_int8()

    def layer_trinary(self) -> Int8Array:
        """-1 / 0 / 100 by the layer's thresholds."""
        return self.layer.to_trinary()


def full_projection(
    mesh: trimesh.Trimesh,
    spec: GridSpec,
    z_min: float = 0.05,
    z_max: float = 1.8,
    floor_z: float | None = None,
    frame_to_map: npt.ArrayLike | None = None,
) -> Int8Array:
    """Project the whole mesh at once: int8 [iy, ix] on ``spec``.

    100 where any triangle has a part with height above the floor in [z_min, z_max]; 0 where
    only geometry below the band (the floor) lies; -1 where the mesh has nothing. Heights are in
    the mesh frame; ``frame_to_map`` places the mesh on the map (rotation about z + translation).
    """
    if z_max <= z_min:
        raise InputError(f"band z_max {z_max} must be above z_min {z_min}")
    t = check_vertical_transform(frame_to_map)
    floor = estimate_floor_z(mesh) if floor_z is None else float(floor_z)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    vm = v @ t[:3, :3].T + t[:3, 3]
    g = spec.world_to_grid(vm[:, :2])
    occ = np.zeros(spec.shape, dtype=np.uint8)
    below = np.zeros(spec.shape, dtype=np.uint8)
    _rasterise_band(
        np.ascontiguousarray(g[:, 0]),
        np.ascontiguousarray(g[:, 1]),
        np.ascontiguousarray(v[:, 2] - floor),
        np.ascontiguousarray(np.asarray(mesh.faces, dtype=np.int64)),
        float(z_min),
        float(z_max),
        occ,
        below,
    )
    out = np.full(spec.shape, -1, dtype=np.int8)
    out[below > 0] = 0
    out[occ > 0] = 100
    return out


# ------------------------------------------------------------------------------------------------
# alignment-aware mapping with a replayable observation log


@dataclass(frozen=True, slots=True)
class HmdObservation:
    """One sweep as recorded: the head pose in the headset frame and the epoch it was made in.

    Attributes:
        epoch: alignment epoch (see :class:`augmap.hmd.alignment.HmdAlignment`).
        head_pose: 4x4 head pose in the headset frame, row-major nested tuples.
        stamp: time of the sweep (s).
        engine: index of the ray engine (mesh version) it was cast into.
    """

    epoch: int
    head_pose: tuple[tuple[float, ...], ...]
    stamp: float
    engine: int

    def matrix(self) -> FloatArray:
        return np.asarray(self.head_pose, dtype=np.float64)


class HmdMapper:
    """The headset layer as the session keeps it: sweeps under an alignment, re-projectable.

    Observations are refused (:class:`~augmap.errors.StateError`, with the reason) while the
    alignment is not tracking. Each accepted sweep is recorded with its epoch, so when an
    epoch's alignment is refined or corrected, :meth:`sync` rebuilds the layer from the log
    with the new transforms instead of stacking the old, misplaced evidence under the new.
    """

    def __init__(
        self,
        spec: GridSpec,
        engine: RayEngine,
        alignment: HmdAlignment,
        config: HmdSensorConfig | None = None,
    ) -> None:
        self.lidar = VirtualLidar(spec, config)
        self.alignment = alignment
        self.engines: list[RayEngine] = [engine]
        self.observations: list[HmdObservation] = []
        self._used: dict[int, int] = {}  # epoch -> alignment version the layer was built with

    @property
    def spec(self) -> GridSpec:
        return self.lidar.spec

    @property
    def config(self) -> HmdSensorConfig:
        return self.lidar.config

    def set_engine(self, engine: RayEngine) -> None:
        """A new mesh (the headset refined its spatial map): used by later sweeps."""
        self.engines.append(engine)

    def observe(self, head_pose: npt.ArrayLike, stamp: float | None = None) -> Window:
        """One sweep from a head pose in the headset frame; the changed window.

        Raises :class:`~augmap.errors.StateError` unless the alignment is tracking.
        """
        a = self.alignment.require_tracking()
        head = np.asarray(head_pose, dtype=np.float64)
        if head.shape != (4, 4) or not np.isfinite(head).all():
            raise InputError(f"head pose must be a finite 4x4 matrix, got shape {head.shape}")
        win = self.sync()
        obs = HmdObservation(
            a.epoch,
            tuple(tuple(float(v) for v in row) for row in head),
            time.time() if stamp is None else float(stamp),
            len(self.engines) - 1,
        )
        w = self.lidar.observe(self.engines[obs.engine], head, frame_to_map=a.matrix())
        self.observations.append(obs)
        self._used[a.epoch] = a.version
        return w.union(win)

    def stale(self) -> bool:
        """Whether some epoch's alignment changed since the layer was built."""
        eps = self.alignment.epochs
        return any(eps[e].version != v for e, v in self._used.items())

    def sync(self) -> Window:
        """Rebuild the layer if an epoch's alignment changed; the window that changed."""
        if not self.stale():
            return Window(0, 0, 0, 0)
        return self.rebuild()

    def rebuild(self) -> Window:
        """Replay every recorded sweep with its epoch's current alignment."""
        before = self.lidar.layer.logodds.copy()
        self.lidar.reset()
        eps = self.alignment.epochs
        for obs in self.observations:
            self.lidar.observe(
                self.engines[obs.engine], obs.matrix(), frame_to_map=eps[obs.epoch].matrix()
            )
        self._used = {e: eps[e].version for e in {o.epoch for o in self.observations}}
        diff = np.argwhere(before != self.lidar.layer.logodds)
        if len(diff) == 0:
            return Window(0, 0, 0, 0)
        lo = diff.min(axis=0)
        hi = diff.max(axis=0) + 1
        return Window(int(lo[1]), int(lo[0]), int(hi[1]), int(hi[0]))

    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        self.lidar.grow_to(spec, offset)

    def layer_int8(self) -> Int8Array:
        return self.lidar.layer_int8()
