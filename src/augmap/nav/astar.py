"""A* on a nav2-valued costmap (numba, 4-ary heap), with optional line-of-sight smoothing.

(Over 800 lines on purpose: plain A*, jump point search and the smoothing all price a step with
the one travel-cost model below and share its numba kernels; split, each would re-derive it.)

The graph: one node per cell of a ``uint8`` costmap on a :class:`~augmap.grid.spec.GridSpec`
(``[iy, ix]``, nav2 values: 0 free, 1..252 graded, 253 inscribed, 254 lethal, 255 unknown),
8-connected by default (4 as an option). Each cell has a *travel multiplier*
``m = 1 + w * cost / 252`` (``w`` = :attr:`AStarConfig.cost_weight`, nav2 Smac's
``cost_travel_multiplier``); cells at or above :attr:`AStarConfig.lethal_cost` (inscribed and
lethal by default) and unknown cells (unless ``allow_unknown``) are not traversable.

A step between neighbouring cell centres costs ``step_length * (m_from + m_to) / 2``: the line
integral of the multiplier along the step, so a path's cost is the same read either way and the
same integral prices the straight segments of a smoothed path. A diagonal step is allowed only
when both cells it passes between are traversable (no corner cutting).

Heuristic (``f = g + h``, in cells): the default is the *octile* distance
``max(dx, dy) + (sqrt(2) - 1) * min(dx, dy)``, the exact step-length distance on an obstacle-free
8-connected grid, times the smallest multiplier (1, a free cell, in plain A*; the one common
multiplier under jump point search), so it is admissible and consistent for this graph and the
returned cost stays optimal. ``"euclidean"`` is the paper's
choice and remains available; it is admissible too but looser, and measured on bench/astar.py
(1000^2 and 4000^2 random grids, the Willow Garage and H-BRS maps) octile closes 1.1-2x fewer
cells and plans 1.3-3x faster for the same optimal cost, hence the default. ``"manhattan"`` is
the tight choice on a 4-connected grid (octile and Euclidean are admissible there as well).

Search: A* with a 4-ary heap (:func:`_astar`). On an 8-connected grid whose traversable cells
all share one multiplier (a binary map such as a raw occupancy map, or ``cost_weight=0``) the
planner uses jump point search instead (Harabor & Grastien 2011, with the rules for no corner
cutting; :attr:`AStarConfig.jump_points`, on by default): the same A* over the same graph and the
same optimal cost, but the many equal-cost orderings of straight and diagonal steps are pruned,
so it closes ~1 % of the nodes (measured: 106 k -> 935 on the 1000^2 random grid) and plans
1.3-4.5x faster there (bench/astar.py). Whether it applies is one vectorised scan of the
costmap per plan; graded (inflated) costmaps always take plain A*. Both are checked against
scipy's Dijkstra in the tests.

Lengths and costs are reported in metres (cost = metres weighted by the multipliers), cells as
``(ix, iy)``, points as map-frame cell centres.

Example::

    planner = AStarPlanner(AStarConfig(cost_weight=2.0))
    path = planner.plan(costmap, spec, start=(1.0, 2.0), goal=(8.5, 4.0))
    path = smooth_path(path, costmap, spec)          # optional line-of-sight shortcuts
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from numba import njit

from augmap.errors import AugmapError, InputError
from augmap.grid.spec import GridSpec
from augmap.merge.costvalues import (
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    MAX_NON_OBSTACLE,
    NO_INFORMATION,
)
from augmap.typing import FloatArray, IntArray, U8Array

Heuristic = Literal["euclidean", "octile", "manhattan"]
NoPathReason = Literal[
    "start_outside", "goal_outside", "start_blocked", "goal_blocked", "unreachable"
]

_HEURISTICS: dict[str, int] = {"euclidean": 0, "octile": 1, "manhattan": 2}
_SQRT2 = math.sqrt(2.0)


class NoPathError(AugmapError):
    """No path exists; :attr:`reason` says why (start/goal outside or blocked, or unreachable)."""

    def __init__(self, reason: NoPathReason, message: str, expanded: int = 0) -> None:
        super().__init__(message)
        self.reason: NoPathReason = reason
        self.expanded = expanded


@dataclass(frozen=True, slots=True)
class AStarConfig:
    """How the costmap becomes a graph.

    Attributes:
        connectivity: 8 (default) or 4 neighbours.
        cost_weight: ``w`` in ``m = 1 + w * cost / 252``; 0 plans the shortest collision-free path.
        lethal_cost: cells with cost >= this are obstacles (253: inscribed too, 254: lethal only).
        allow_unknown: plan through unknown (255) cells, priced as ``unknown_cost``.
        unknown_cost: graded cost given to unknown cells when they are allowed (0..252).
        heuristic: ``"octile"`` (default), ``"euclidean"`` (the paper's) or ``"manhattan"``
            (4-connected only); see the module docstring for why octile is the default.
        jump_points: on an 8-connected grid whose traversable cells all have one multiplier
            (a binary map, or ``cost_weight`` 0), search with jump point search: the same
            optimal cost, far fewer nodes (``Path.expanded`` then counts jump points). Graded
            costmaps always use plain A*.
    """

    connectivity: int = 8
    cost_weight: float = 2.0
    lethal_cost: int = INSCRIBED_INFLATED_OBSTACLE
    allow_unknown: bool = False
    unknown_cost: int = MAX_NON_OBSTACLE
    heuristic: Heuristic = "octile"
    jump_points: bool = True

    def __post_init__(self) -> None:
        if self.connectivity not in (4, 8):
            raise InputError(f"connectivity must be 4 or 8, got {self.connectivity!r}")
        if not (math.isfinite(self.cost_weight) and self.cost_weight >= 0):
            raise InputError(f"cost_weight must be a finite number >= 0, got {self.cost_weight!r}")
        if not 1 <= self.lethal_cost <= 255:
            raise InputError(f"lethal_cost must be in 1..255, got {self.lethal_cost!r}")
        if not 0 <= self.unknown_cost <= MAX_NON_OBSTACLE:
            raise InputError(f"unknown_cost must be in 0..252, got {self.unknown_cost!r}")
        if self.heuristic not in _HEURISTICS:
            raise InputError(
                f"heuristic must be one of {sorted(_HEURISTICS)}, got {self.heuristic!r}"
            )
        if self.heuristic == "manhattan" and self.connectivity == 8:
            raise InputError(
                "heuristic 'manhattan' overestimates on an 8-connected grid; use 4 or 'octile'"
            )

    def multipliers(self) -> FloatArray:
        """(256,) travel multiplier per cost value; ``inf`` marks a non-traversable value."""
        c = np.arange(256, dtype=np.float64)
        lut = 1.0 + self.cost_weight * np.minimum(c, MAX_NON_OBSTACLE) / MAX_NON_OBSTACLE
        lut[c >= self.lethal_cost] = np.inf
        if self.allow_unknown:
            lut[NO_INFORMATION] = 1.0 + self.cost_weight * self.unknown_cost / MAX_NON_OBSTACLE
        else:
            lut[NO_INFORMATION] = np.inf
        return lut

    def traversable(self, costmap: U8Array) -> npt.NDArray[np.bool_]:
        """Boolean mask ``[iy, ix]`` of the cells a path may use."""
        return np.isfinite(self.multipliers()[np.asarray(costmap, dtype=np.uint8)])


@dataclass(frozen=True)
class Path:
    """A planned path.

    Attributes:
        cells: (N, 2) int64 cells (ix, iy), start first; after smoothing only the waypoints.
        points: (N, 2) float64 map-frame metres of those cells' centres.
        length_m: Euclidean length of the polyline (m).
        cost: the multiplier-weighted length (m); equals ``length_m`` on free cells.
        expanded: nodes A* closed to find it (jump points, when jump point search applied).
        time_s: wall time of the search (and of the smoothing, when smoothed).
        smoothed: whether line-of-sight shortcuts were applied.
    """

    cells: IntArray
    points: FloatArray
    length_m: float
    cost: float
    expanded: int
    time_s: float = 0.0
    smoothed: bool = False
    config: AStarConfig = field(default_factory=AStarConfig)

    def __len__(self) -> int:
        return int(self.cells.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (the ``augmap plan`` output)."""
        return {
            "length_m": self.length_m,
            "cost": self.cost,
            "cells": self.cells.tolist(),
            "points": [[float(x), float(y)] for x, y in self.points],
            "expanded": self.expanded,
            "time_s": self.time_s,
            "smoothed": self.smoothed,
        }

    def dense_cells(self) -> IntArray:
        """Every cell the path passes through (the smoothed segments traversed), in order."""
        if len(self) < 2:
            return self.cells.copy()
        return _dense_cells(self.cells.astype(np.int64))


# ---------------------------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _sift_up(h: FloatArray, i: int, f: float, n: float) -> None:
    # 4-ary heap of (f, cell) pairs interleaved in one array (children of i: 4i+1 .. 4i+4)
    while i > 0:
        p = (i - 1) >> 2
        fp = h[2 * p]
        if f < fp:
            h[2 * i] = fp
            h[2 * i + 1] = h[2 * p + 1]
            i = p
        else:
            break
    h[2 * i] = f
    h[2 * i + 1] = n


@njit(cache=True, inline="always")
def _sift_down(h: FloatArray, size: int) -> None:
    f = h[2 * size]
    n = h[2 * size + 1]
    i = 0
    while True:
        c = 4 * i + 1
        if c >= size:
            break
        m = c
        fm = h[2 * c]
        for j in range(c + 1, min(c + 4, size)):
            if h[2 * j] < fm:
                fm = h[2 * j]
                m = j
        if fm < f:
            h[2 * i] = fm
            h[2 * i + 1] = h[2 * m + 1]
            i = m
        else:
            break
    h[2 * i] = f
    h[2 * i + 1] = n


@njit(cache=True, inline="always")
def _heur(kind: int, x: int, y: int, gx: int, gy: int) -> float:
    dx = abs(x - gx)
    dy = abs(y - gy)
    if kind == 0:
        return math.sqrt(dx * dx + dy * dy)
    if kind == 1:
        return max(dx, dy) + (1.4142135623730951 - 1.0) * min(dx, dy)
    return float(dx + dy)


@njit(cache=True)
def _astar(
    cost: U8Array,
    lut: FloatArray,
    start: int,
    goal: int,
    conn8: bool,
    hkind: int,
    g: FloatArray,
    parent: npt.NDArray[np.int32],
    state: npt.NDArray[np.int32],
    gen: int,
) -> tuple[bool, int, float]:
    """Search on the flat costmap ``cost`` (H, W). Returns (found, expanded, g_goal in cells).

    ``state[i] == 2 * gen`` marks an open cell (``g``/``parent`` valid), ``2 * gen + 1`` a
    closed one; anything lower is untouched, so the work arrays never need clearing.

    The open list is a 4-ary heap on f with lazy deletion (a closed cell popped again is
    skipped; on these grids that beats a decrease-key heap, whose position bookkeeping costs
    more than the stale pops it saves), its (f, cell) pairs interleaved in one float64 array
    so a node's four children share cache lines; plus a LIFO stack for successors whose f
    equals the f being expanded: with a consistent heuristic they are minimal, so they skip the
    heap entirely and ties go depth-first, i.e. toward larger g (grids with integer-valued f
    have very many such ties). "Equal" is up to a relative 1e-12, so that rounding in the
    running sums of g does not split exact ties (on a binary map f takes values a + b sqrt(2),
    which differ by far more than that when they differ at all); expanding a cell whose f
    exceeds the minimum by that much can cost at most that much, i.e. float rounding.
    """
    H, W = cost.shape
    open_mark = 2 * gen
    closed_mark = 2 * gen + 1
    gx = goal % W
    gy = goal // W
    cap = 4096
    hp = np.empty(2 * cap, dtype=np.float64)
    stack = np.empty(1024, dtype=np.int32)
    ns = 0
    sx = start % W
    sy = start // W
    g[start] = 0.0
    parent[start] = start
    state[start] = open_mark
    fcur = _heur(hkind, sx, sy, gx, gy)
    lim = fcur * (1.0 + 1e-12)
    hp[0] = fcur
    hp[1] = start
    size = 1
    expanded = 0
    flat = cost.ravel()
    inv_w = 1.0 / W
    DX = (1, -1, 0, 0, 1, -1, 1, -1)
    DY = (0, 0, 1, -1, 1, 1, -1, -1)
    nk = 8 if conn8 else 4
    while size > 0 or ns > 0:
        if ns > 0:
            ns -= 1
            cur = stack[ns]
        else:
            cur = int(hp[1])
            fcur = hp[0]
            lim = fcur * (1.0 + 1e-12)
            size -= 1
            if size > 0:
                _sift_down(hp, size)
        if state[cur] == closed_mark:
            continue
        state[cur] = closed_mark
        expanded += 1
        if cur == goal:
            return True, expanded, g[cur]
        # cur // W without an integer division: the float quotient is off by at most one
        cy = int(cur * inv_w)
        cx = cur - cy * W
        if cx < 0:
            cy -= 1
            cx += W
        elif cx >= W:
            cy += 1
            cx -= W
        mc = lut[flat[cur]]
        gc = g[cur]
        for k in range(nk):
            nx = cx + DX[k]
            ny = cy + DY[k]
            if nx < 0 or nx >= W or ny < 0 or ny >= H:
                continue
            nb = ny * W + nx
            st = state[nb]
            if st == closed_mark:
                continue
            mn = lut[flat[nb]]
            if mn == np.inf:
                continue
            if k >= 4:
                # no corner cutting: both cells beside the diagonal must be traversable
                if lut[flat[cy * W + nx]] == np.inf or lut[flat[ny * W + cx]] == np.inf:
                    continue
                ng = gc + 0.7071067811865476 * (mc + mn)
            else:
                ng = gc + 0.5 * (mc + mn)
            if st == open_mark and ng >= g[nb]:
                continue
            g[nb] = ng
            parent[nb] = cur
            state[nb] = open_mark
            fn = ng + _heur(hkind, nx, ny, gx, gy)
            if fn <= lim:
                if ns == stack.shape[0]:
                    grown = np.empty(2 * ns, dtype=np.int32)
                    grown[:ns] = stack[:ns]
                    stack = grown
                stack[ns] = nb
                ns += 1
                continue
            if size == cap:
                cap *= 2
                nh = np.empty(2 * cap, dtype=np.float64)
                nh[: 2 * size] = hp[: 2 * size]
                hp = nh
            _sift_up(hp, size, fn, nb)
            size += 1
    return False, expanded, np.inf


@njit(cache=True)
def _uniform_scan(flat: U8Array, below: int) -> tuple[int, int, int]:
    """(lowest, highest) value < ``below`` in ``flat`` (255, 0 if none) and the highest value;
    written as selects so that it vectorises (a few ms on 16 M cells)."""
    lo = np.uint8(255)
    hi = np.uint8(0)
    top = np.uint8(0)
    lim = np.uint8(below) if below < 255 else np.uint8(255)
    for i in range(flat.shape[0]):
        v = flat[i]
        a = v if v < lim else np.uint8(0)
        b = v if v < lim else np.uint8(255)
        hi = max(hi, a)
        lo = min(lo, b)
        top = max(top, v)
    return int(lo), int(hi), int(top)


@njit(cache=True)
def _padded_free(cost: U8Array, lut: FloatArray, ok: U8Array) -> None:
    """``ok`` ((H + 2) * (W + 2)): 1 where the cell is traversable, with a blocked border, so
    jump scans need no bounds checks."""
    H, W = cost.shape
    W2 = W + 2
    ok[:W2] = 0
    ok[(H + 1) * W2 :] = 0
    for y in range(H):
        r = (y + 1) * W2
        ok[r] = 0
        ok[r + W + 1] = 0
        for x in range(W):
            ok[r + x + 1] = lut[cost[y, x]] != np.inf


@njit(cache=True, inline="always")
def _jump_straight(ok: U8Array, i: int, d: int, side: int, goal: int) -> int:
    """Jump from padded index ``i`` by ``d`` (+-1 or +-row); ``side`` is the perpendicular
    step. The first cell with a forced neighbour (a free side cell whose cell behind is
    blocked), the goal, or -1 at an obstacle."""
    while True:
        i += d
        if not ok[i]:
            return -1
        if i == goal:
            return i
        if (ok[i + side] and not ok[i + side - d]) or (ok[i - side] and not ok[i - side - d]):
            return i


@njit(cache=True)
def _jump_diagonal(ok: U8Array, i: int, dx: int, dy: int, goal: int) -> int:
    """Jump diagonally by ``dx + dy`` (dy +-row), no corner cutting; stops where a side jump
    finds a jump point."""
    while True:
        if not (ok[i + dx] and ok[i + dy] and ok[i + dx + dy]):
            return -1
        i += dx + dy
        if i == goal:
            return i
        if _jump_straight(ok, i, dx, dy, goal) >= 0 or _jump_straight(ok, i, dy, dx, goal) >= 0:
            return i


@njit(cache=True)
def _jps(
    ok: U8Array,
    W: int,
    m: float,
    start: int,
    goal: int,
    hkind: int,
    g: FloatArray,
    parent: npt.NDArray[np.int32],
    state: npt.NDArray[np.int32],
    gen: int,
) -> tuple[bool, int, float]:
    """Jump point search (Harabor & Grastien 2011, the no-corner-cutting rules) for a grid whose
    traversable cells all have multiplier ``m``: A* over jump points only, with the symmetric
    equal-cost detours pruned; the same optimal cost as :func:`_astar` on the same graph.
    ``ok`` is :func:`_padded_free`'s grid; ``start``/``goal``/``parent`` and the work arrays use
    unpadded flat indices. ``parent`` links jump points (straight or diagonal runs between
    them); ``expanded`` counts the jump points closed. Returns (found, expanded, g_goal)."""
    W2 = W + 2
    open_mark = 2 * gen
    closed_mark = 2 * gen + 1
    gx = goal % W
    gy = goal // W
    gpad = (gy + 1) * W2 + gx + 1
    cap = 1024
    hp = np.empty(2 * cap, dtype=np.float64)
    g[start] = 0.0
    parent[start] = start
    state[start] = open_mark
    hp[0] = m * _heur(hkind, start % W, start // W, gx, gy)
    hp[1] = start
    size = 1
    expanded = 0
    dirs = np.empty((8, 2), dtype=np.int64)
    ALLX = (1, -1, 0, 0, 1, -1, 1, -1)
    ALLY = (0, 0, 1, -1, 1, 1, -1, -1)
    diag = m * 1.4142135623730951
    while size > 0:
        cur = int(hp[1])
        size -= 1
        if size > 0:
            _sift_down(hp, size)
        if state[cur] == closed_mark:
            continue
        state[cur] = closed_mark
        expanded += 1
        if cur == goal:
            return True, expanded, g[cur]
        cx = cur % W
        cy = cur // W
        ci = (cy + 1) * W2 + cx + 1
        p = parent[cur]
        nd = 0
        if p == cur:
            for k in range(8):
                dirs[nd, 0] = ALLX[k]
                dirs[nd, 1] = ALLY[k]
                nd += 1
        else:
            px = p % W
            py = p // W
            ddx = (cx > px) - (cx < px)
            ddy = (cy > py) - (cy < py)
            if ddx != 0 and ddy != 0:
                dirs[0, 0], dirs[0, 1] = ddx, 0
                dirs[1, 0], dirs[1, 1] = 0, ddy
                dirs[2, 0], dirs[2, 1] = ddx, ddy
                nd = 3
            elif ddx != 0:
                dirs[0, 0], dirs[0, 1] = ddx, 0
                nd = 1
                for sd in (1, -1):
                    if ok[ci + sd * W2] and not ok[ci + sd * W2 - ddx]:
                        dirs[nd, 0], dirs[nd, 1] = 0, sd
                        dirs[nd + 1, 0], dirs[nd + 1, 1] = ddx, sd
                        nd += 2
            else:
                dirs[0, 0], dirs[0, 1] = 0, ddy
                nd = 1
                for sd in (1, -1):
                    if ok[ci + sd] and not ok[ci + sd - ddy * W2]:
                        dirs[nd, 0], dirs[nd, 1] = sd, 0
                        dirs[nd + 1, 0], dirs[nd + 1, 1] = sd, ddy
                        nd += 2
        gc = g[cur]
        for q in range(nd):
            dx = dirs[q, 0]
            dy = dirs[q, 1]
            if dx != 0 and dy != 0:
                jp = _jump_diagonal(ok, ci, dx, dy * W2, gpad)
            elif dx != 0:
                jp = _jump_straight(ok, ci, dx, W2, gpad)
            else:
                jp = _jump_straight(ok, ci, dy * W2, 1, gpad)
            if jp < 0:
                continue
            jy = jp // W2 - 1
            jx = jp - (jy + 1) * W2 - 1
            j = jy * W + jx
            if dx != 0 and dy != 0:
                ng = gc + diag * abs(jx - cx)
            else:
                ng = gc + m * (abs(jx - cx) + abs(jy - cy))
            st = state[j]
            if st == closed_mark or (st == open_mark and ng >= g[j]):
                continue
            g[j] = ng
            parent[j] = cur
            state[j] = open_mark
            if size == cap:
                cap *= 2
                nh = np.empty(2 * cap, dtype=np.float64)
                nh[: 2 * size] = hp[: 2 * size]
                hp = nh
            _sift_up(hp, size, ng + m * _heur(hkind, jx, jy, gx, gy), j)
            size += 1
    return False, expanded, np.inf


@njit(cache=True)
def _trace_back(parent: npt.NDArray[np.int32], start: int, goal: int, W: int) -> IntArray:
    n = 1
    cur = goal
    while cur != start:
        cur = parent[cur]
        n += 1
    out = np.empty((n, 2), dtype=np.int64)
    cur = goal
    for i in range(n - 1, -1, -1):
        out[i, 0] = cur % W
        out[i, 1] = cur // W
        cur = parent[cur]
    return out


@njit(cache=True, inline="always")
def _next_axis(kx: int, ky: int, adx: int, ady: int) -> int:
    """Which border a centre-to-centre segment crosses next: 0 x, 1 y, 2 both (a lattice corner).

    Exact integer test: the k-th x border lies at t = (2k + 1) / (2 |dx|).
    """
    if adx == 0:
        return 1
    if ady == 0:
        return 0
    a = (2 * kx + 1) * ady
    b = (2 * ky + 1) * adx
    if a < b:
        return 0
    if b < a:
        return 1
    return 2


@njit(cache=True)
def _segment(cost: U8Array, lut: FloatArray, x0: int, y0: int, x1: int, y1: int) -> float:
    """Line integral (cells) of the multiplier between two cell centres; inf if it meets an
    obstacle (a pass exactly through a lattice corner needs both side cells traversable)."""
    H, W = cost.shape
    ix = x0
    iy = y0
    adx = abs(x1 - x0)
    ady = abs(y1 - y0)
    sx = 1 if x1 > x0 else -1
    sy = 1 if y1 > y0 else -1
    length = math.sqrt(adx * adx + ady * ady)
    m = lut[cost[iy, ix]]
    if m == np.inf:
        return np.inf
    if adx == 0 and ady == 0:
        return 0.0
    kx = 0
    ky = 0
    t = 0.0
    total = 0.0
    while kx < adx or ky < ady:
        axis = _next_axis(kx, ky, adx, ady)
        tn = (2 * kx + 1) / (2.0 * adx) if axis == 0 else (2 * ky + 1) / (2.0 * ady)
        total += (tn - t) * length * m
        t = tn
        if axis == 0:
            ix += sx
            kx += 1
        elif axis == 1:
            iy += sy
            ky += 1
        else:
            if lut[cost[iy, ix + sx]] == np.inf or lut[cost[iy + sy, ix]] == np.inf:
                return np.inf
            ix += sx
            iy += sy
            kx += 1
            ky += 1
        if ix < 0 or ix >= W or iy < 0 or iy >= H:
            return np.inf
        m = lut[cost[iy, ix]]
        if m == np.inf:
            return np.inf
    total += (1.0 - t) * length * m
    return total


@njit(cache=True)
def _smooth(cost: U8Array, lut: FloatArray, cells: IntArray, tol: float) -> IntArray:
    """Greedy line-of-sight shortcuts: from each kept waypoint, jump to the farthest later cell
    whose straight segment is obstacle-free and no more costly than the path it replaces."""
    n = cells.shape[0]
    prefix = np.zeros(n, dtype=np.float64)
    for i in range(1, n):
        c = _segment(cost, lut, cells[i - 1, 0], cells[i - 1, 1], cells[i, 0], cells[i, 1])
        prefix[i] = prefix[i - 1] + c
    keep = np.empty(n, dtype=np.int64)
    k = 0
    keep[k] = 0
    k += 1
    i = 0
    while i < n - 1:
        best = i + 1
        j = i + 2
        while j < n:
            c = _segment(cost, lut, cells[i, 0], cells[i, 1], cells[j, 0], cells[j, 1])
            if c == np.inf or c > (prefix[j] - prefix[i]) * (1.0 + tol) + 1e-9:
                break
            best = j
            j += 1
        keep[k] = best
        k += 1
        i = best
    return cells[keep[:k]].copy()


@njit(cache=True)
def _polyline_cost(cost: U8Array, lut: FloatArray, cells: IntArray) -> float:
    total = 0.0
    for i in range(1, cells.shape[0]):
        c = _segment(cost, lut, cells[i - 1, 0], cells[i - 1, 1], cells[i, 0], cells[i, 1])
        total += c
    return total


@njit(cache=True)
def _dense_cells(cells: IntArray) -> IntArray:
    total = 1
    for i in range(1, cells.shape[0]):
        total += abs(cells[i, 0] - cells[i - 1, 0]) + abs(cells[i, 1] - cells[i - 1, 1]) + 1
    out = np.empty((total, 2), dtype=np.int64)
    n = 0
    out[n, 0] = cells[0, 0]
    out[n, 1] = cells[0, 1]
    n += 1
    for i in range(1, cells.shape[0]):
        x0, y0, x1, y1 = cells[i - 1, 0], cells[i - 1, 1], cells[i, 0], cells[i, 1]
        cap = abs(x1 - x0) + abs(y1 - y0) + 2
        bx = np.empty(cap, dtype=np.int64)
        by = np.empty(cap, dtype=np.int64)
        m = _geom_segment(x0, y0, x1, y1, bx, by)
        for q in range(1, m):
            out[n, 0] = bx[q]
            out[n, 1] = by[q]
            n += 1
    return out[:n].copy()


@njit(cache=True)
def _geom_segment(x0: int, y0: int, x1: int, y1: int, out_x: IntArray, out_y: IntArray) -> int:
    """Cells visited between two cell centres (corner passes step diagonally)."""
    ix = x0
    iy = y0
    adx = abs(x1 - x0)
    ady = abs(y1 - y0)
    sx = 1 if x1 > x0 else -1
    sy = 1 if y1 > y0 else -1
    n = 0
    out_x[n] = ix
    out_y[n] = iy
    n += 1
    kx = 0
    ky = 0
    while kx < adx or ky < ady:
        axis = _next_axis(kx, ky, adx, ady)
        if axis != 1:
            ix += sx
            kx += 1
        if axis != 0:
            iy += sy
            ky += 1
        out_x[n] = ix
        out_y[n] = iy
        n += 1
    return n


# ---------------------------------------------------------------------------------------------
# Python API
# ---------------------------------------------------------------------------------------------


def _check_costmap(costmap: npt.ArrayLike, spec: GridSpec) -> U8Array:
    c = np.asarray(costmap)
    if c.dtype != np.uint8:
        raise InputError(f"costmap must be uint8 nav2 costs, got dtype {c.dtype}")
    if c.shape != spec.shape:
        raise InputError(
            f"costmap shape {c.shape} does not match the spec's (height, width) {spec.shape}"
        )
    return np.ascontiguousarray(c)


def _cost_name(v: int) -> str:
    return {
        LETHAL_OBSTACLE: "lethal",
        INSCRIBED_INFLATED_OBSTACLE: "inscribed",
        NO_INFORMATION: "unknown",
    }.get(v, "graded")


class AStarPlanner:
    """A* planner that keeps its work arrays between plans on same-sized costmaps.

    Cheap to call every control tick (a replanner does): the per-cell arrays are allocated once
    per costmap size and never cleared (a generation stamp tells stale entries apart).
    """

    def __init__(self, config: AStarConfig | None = None) -> None:
        self.config = config if config is not None else AStarConfig()
        self._lut = self.config.multipliers()
        self._shape: tuple[int, int] = (0, 0)
        self._g = np.empty(0, dtype=np.float64)
        self._parent = np.empty(0, dtype=np.int32)
        self._state = np.empty(0, dtype=np.int32)
        self._ok = np.empty(0, dtype=np.uint8)
        self._gen = 0

    def warmup(self) -> None:
        """Load (or compile) the numba kernels now, so the first timed plan measures planning."""
        spec = GridSpec(1.0, 4, 4)
        cost = np.zeros(spec.shape, np.uint8)
        cost[1, 1] = LETHAL_OBSTACLE
        smooth_path(self.plan_cells(cost, spec, (0, 0), (3, 3)), cost, spec)  # jump points
        cost[2, 2] = 100
        self.plan_cells(cost, spec, (0, 0), (3, 3))  # graded: plain A*
        self._shape = (0, 0)

    def _workspace(self, shape: tuple[int, int]) -> None:
        n = shape[0] * shape[1]
        if shape != self._shape or self._gen > 1_000_000_000:
            self._g = np.empty(n, dtype=np.float64)
            self._parent = np.empty(n, dtype=np.int32)
            self._state = np.zeros(n, dtype=np.int32)
            self._shape = shape
            self._gen = 0
        self._gen += 1

    def _uniform_multiplier(self, c: U8Array) -> float:
        """The one multiplier of every traversable cell of ``c`` on an 8-connected grid, or 0
        if they differ (or the grid is 4-connected): whether jump point search applies."""
        cfg = self.config
        if cfg.connectivity != 8:
            return 0.0
        lut = self._lut
        if cfg.cost_weight == 0.0:
            return 1.0
        lo, hi, top = _uniform_scan(c.ravel(), min(cfg.lethal_cost, NO_INFORMATION))
        ms: set[float] = set()
        if lo <= hi:  # the multiplier is monotone in the value, so lo and hi bound the rest
            ms.update((float(lut[lo]), float(lut[hi])))
        if top == NO_INFORMATION and cfg.allow_unknown:
            ms.add(float(lut[NO_INFORMATION]))
        ms.discard(math.inf)
        return ms.pop() if len(ms) == 1 else 0.0

    def plan(
        self,
        costmap: npt.ArrayLike,
        spec: GridSpec,
        start: tuple[float, float] | npt.ArrayLike,
        goal: tuple[float, float] | npt.ArrayLike,
    ) -> Path:
        """Plan between two map-frame points (m). Raises :class:`NoPathError`."""
        s = np.asarray(start, dtype=np.float64).reshape(2)
        t = np.asarray(goal, dtype=np.float64).reshape(2)
        cells = spec.world_to_cell(np.stack([s, t]))
        for name, xy, cell in (("start", s, cells[0]), ("goal", t, cells[1])):
            if not spec.contains(cell)[0]:
                raise NoPathError(
                    "start_outside" if name == "start" else "goal_outside",
                    f"{name} ({xy[0]:.3f}, {xy[1]:.3f}) m is outside the map (cell "
                    f"({cell[0]}, {cell[1]}), map {spec.width} x {spec.height} cells, "
                    f"bbox {tuple(round(v, 3) for v in spec.bbox())})",
                )
        return self.plan_cells(
            costmap,
            spec,
            (int(cells[0, 0]), int(cells[0, 1])),
            (int(cells[1, 0]), int(cells[1, 1])),
        )

    def plan_cells(
        self, costmap: npt.ArrayLike, spec: GridSpec, start: tuple[int, int], goal: tuple[int, int]
    ) -> Path:
        """Plan between two cells (ix, iy). Raises :class:`NoPathError`."""
        t0 = time.perf_counter()
        c = _check_costmap(costmap, spec)
        H, W = c.shape
        for name, (ix, iy) in (("start", start), ("goal", goal)):
            if not (0 <= ix < W and 0 <= iy < H):
                raise NoPathError(
                    "start_outside" if name == "start" else "goal_outside",
                    f"{name} cell ({ix}, {iy}) is outside the map ({W} x {H} cells)",
                )
            v = int(c[iy, ix])
            if not np.isfinite(self._lut[v]):
                xy = spec.cell_to_world([[ix, iy]])[0]
                raise NoPathError(
                    "start_blocked" if name == "start" else "goal_blocked",
                    f"{name} cell ({ix}, {iy}) at ({xy[0]:.3f}, {xy[1]:.3f}) m is not traversable "
                    f"(cost {v}, {_cost_name(v)})",
                )
        self._workspace((H, W))
        s = start[1] * W + start[0]
        t = goal[1] * W + goal[0]
        hkind = _HEURISTICS[self.config.heuristic]
        m = self._uniform_multiplier(c) if self.config.jump_points else 0.0
        if m > 0.0:
            if self._ok.shape[0] != (H + 2) * (W + 2):
                self._ok = np.empty((H + 2) * (W + 2), dtype=np.uint8)
            _padded_free(c, self._lut, self._ok)
            found, expanded, g_goal = _jps(
                self._ok, W, m, s, t, hkind, self._g, self._parent, self._state, self._gen
            )
        else:
            found, expanded, g_goal = _astar(
                c,
                self._lut,
                s,
                t,
                self.config.connectivity == 8,
                hkind,
                self._g,
                self._parent,
                self._state,
                self._gen,
            )
        if not found:
            what = "jump points expanded" if m > 0.0 else "cells reachable"
            raise NoPathError(
                "unreachable",
                f"goal cell ({goal[0]}, {goal[1]}) is unreachable from start cell ({start[0]}, "
                f"{start[1]}): {expanded} {what}, none is the goal",
                expanded=int(expanded),
            )
        cells = _trace_back(self._parent, s, t, W)
        if m > 0.0 and len(cells) > 1:
            cells = _dense_cells(cells)  # jump point to jump point runs -> every cell
        return _make_path(
            cells,
            spec,
            float(g_goal) * spec.resolution,
            int(expanded),
            time.perf_counter() - t0,
            False,
            self.config,
        )


def _make_path(
    cells: IntArray,
    spec: GridSpec,
    cost_m: float,
    expanded: int,
    time_s: float,
    smoothed: bool,
    config: AStarConfig,
) -> Path:
    d = np.diff(cells.astype(np.float64), axis=0)
    length = float(np.hypot(d[:, 0], d[:, 1]).sum()) * spec.resolution if len(d) else 0.0
    return Path(
        cells=cells,
        points=spec.cell_to_world(cells),
        length_m=length,
        cost=cost_m,
        expanded=expanded,
        time_s=time_s,
        smoothed=smoothed,
        config=config,
    )


def plan(
    costmap: npt.ArrayLike,
    spec: GridSpec,
    start: tuple[float, float] | npt.ArrayLike,
    goal: tuple[float, float] | npt.ArrayLike,
    config: AStarConfig | None = None,
    smooth: bool = False,
) -> Path:
    """One-shot A* between map-frame points (m); ``smooth`` applies :func:`smooth_path`."""
    path = AStarPlanner(config).plan(costmap, spec, start, goal)
    return smooth_path(path, costmap, spec) if smooth else path


def smooth_path(path: Path, costmap: npt.ArrayLike, spec: GridSpec, tolerance: float = 0.0) -> Path:
    """Line-of-sight shortcuts over a planned path (a separate, optional step).

    From each kept waypoint the path jumps to the farthest later cell whose straight segment
    crosses only traversable cells (corner passes need both side cells free) and costs at most
    ``(1 + tolerance)`` times the stretch it replaces, so smoothing never cuts through graded
    cost it would otherwise avoid. Cost is the multiplier's line integral along the segments.
    """
    t0 = time.perf_counter()
    c = _check_costmap(costmap, spec)
    if len(path) <= 2:
        return replace(path, smoothed=True)
    lut = path.config.multipliers()
    cells = _smooth(c, lut, np.ascontiguousarray(path.cells, dtype=np.int64), float(tolerance))
    cost = _polyline_cost(c, lut, cells) * spec.resolution
    out = _make_path(
        cells, spec, cost, path.expanded, path.time_s + time.perf_counter() - t0, True, path.config
    )
    return out


def path_cost(
    cells: npt.ArrayLike, costmap: npt.ArrayLike, spec: GridSpec, config: AStarConfig | None = None
) -> float:
    """Multiplier-weighted length (m) of a polyline through cell centres; inf if it is blocked."""
    c = _check_costmap(costmap, spec)
    cfg = config if config is not None else AStarConfig()
    arr = np.ascontiguousarray(np.asarray(cells, dtype=np.int64).reshape(-1, 2))
    if arr.shape[0] and not spec.contains(arr).all():
        return math.inf
    return float(_polyline_cost(c, cfg.multipliers(), arr)) * spec.resolution
