"""Scan-to-submap matching: correlative search, branch-and-bound, and bicubic refinement.

(Over 800 lines on purpose: the correlative search, branch-and-bound and the refinement share
the submap grids, the score and the numba kernels that price a pose.)

All kernels work on a submap's probability grid: float32 ``[iy, ix]``, 0 meaning never observed
(read as ``p_min``), cell (0, 0)'s outer corner at ``origin`` (x0, y0) in the submap frame, cells of
``resolution`` metres. Points are (N, 2) float64 in the frame whose pose in the submap frame is
searched (the robot frame).

* :func:`correlative_match` - exhaustive real-time correlative search (Olson 2009; Cartographer's
  ``RealTimeCorrelativeScanMatcher2D``) over angle x translation, scores weighted by a motion prior.
* :func:`refine_pose` - Gauss-Newton / Levenberg-Marquardt on the bicubic (Catmull-Rom) interpolated
  grid with translation and rotation priors (Cartographer's ``CeresScanMatcher2D`` cost).
* :func:`precompute_grids` + :func:`branch_and_bound` - Hess et al. 2016 fast correlative matching
  for loop closure: each level stores the max over a 2^h box, DFS with exact pruning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from augmap.typing import F32Array, FloatArray, U8Array


@dataclass(frozen=True, slots=True)
class MatchResult:
    """A matched pose in the submap frame with its score (mean cell probability of the points)."""

    x: float
    y: float
    yaw: float
    score: float
    info: tuple[float, float, float, float, float, float] | None = None
    """Refinement only: the grid term's Gauss-Newton information (J^T J) at the solution, upper
    triangle (xx, xy, xyaw, yy, yyaw, yawyaw), in the cost's units (priors excluded)."""
    free_yaw: float | None = None
    """Correlative search only: the best yaw under ``free_rotation_cost`` instead of the
    rotation cost (a heading measurement that the prediction does not pull), refined below the
    angular step by a parabola through the best angle's neighbours."""
    raw_score: float | None = None
    """Correlative search only: the scan's score at the chosen pose without the motion prior."""
    at_edge: bool = False
    """Correlative search only: the best raw score (no motion prior) lies on the window's
    translation border (the scan's best fit may lie outside it: the prediction is off by more
    than the window)."""


def angular_step(points: FloatArray, resolution: float, percentile: float = 95.0) -> float:
    """Angle that moves the far points (``percentile`` of ranges) by one cell (Hess eq. 7)."""
    if len(points) == 0:
        return math.radians(1.0)
    d = float(np.percentile(np.hypot(points[:, 0], points[:, 1]), percentile))
    d = max(d, 3.0 * resolution)
    c = 1.0 - resolution * resolution / (2.0 * d * d)
    return float(math.acos(max(-1.0, min(1.0, c))))


# ----------------------------------------------------------------------------------------------
# Correlative search


@nb.njit(cache=True, nogil=True)
def _csm_kernel(
    grid: F32Array,
    x0: float,
    y0: float,
    res: float,
    pmin: float,
    pts: FloatArray,
    cx: float,
    cy: float,
    cyaw: float,
    n_ang: int,
    dang: float,
    n_lin: int,
) -> FloatArray:
    """Scores [angle, dy, dx] (mean cell probability) of the candidates around (cx, cy, cyaw)."""
    H, W = grid.shape
    na = 2 * n_ang + 1
    nl = 2 * n_lin + 1
    out = np.zeros((na, nl, nl), dtype=np.float64)
    n = pts.shape[0]
    for a in range(na):
        da = (a - n_ang) * dang
        th = cyaw + da
        c = math.cos(th)
        s = math.sin(th)
        ix = np.empty(n, dtype=np.int64)
        iy = np.empty(n, dtype=np.int64)
        for i in range(n):
            gx = (c * pts[i, 0] - s * pts[i, 1] + cx - x0) / res
            gy = (s * pts[i, 0] + c * pts[i, 1] + cy - y0) / res
            ix[i] = int(math.floor(gx))
            iy[i] = int(math.floor(gy))
        for j in range(nl):
            dy = j - n_lin
            for k in range(nl):
                dx = k - n_lin
                acc = 0.0
                for i in range(n):
                    u = ix[i] + dx
                    v = iy[i] + dy
                    if u >= 0 and u < W and v >= 0 and v < H:
                        p = grid[v, u]
                        acc += p if p > pmin else pmin
                    else:
                        acc += pmin
                out[a, j, k] = acc / max(n, 1)
    return out


def correlative_match(
    grid: F32Array,
    origin: tuple[float, float],
    resolution: float,
    points: FloatArray,
    initial: tuple[float, float, float],
    linear_window: float,
    angular_window: float,
    angle_step: float | None = None,
    translation_cost: float = 0.1,
    rotation_cost: float = 0.1,
    p_min: float = 0.1,
    yaw_margin: float = 0.0,
    free_rotation_cost: float | None = None,
) -> MatchResult:
    """Best pose of ``points`` in a window around ``initial`` (exhaustive, one-cell steps).

    The returned score is the motion-weighted one (``exp(-(w_t |dt| + w_r |dtheta|)^2)``).
    ``yaw_margin`` > 0 treats the heading as ambiguous when several angles score within that
    relative margin of the best: of those, the angle closest to ``initial``'s yaw wins (the
    prediction's heading is kept unless the scan clearly disagrees). This biases the heading
    towards the prediction, so it only suits unbiased odometry (see docs/slam-notes.md).
    With ``free_rotation_cost`` the result also carries ``free_yaw``, the best angle when the
    rotation cost is that one instead (the same scores, re-weighted).
    """
    step = angle_step if angle_step is not None else angular_step(points, resolution)
    n_ang = max(0, math.ceil(angular_window / step))
    n_lin = max(0, math.ceil(linear_window / resolution))
    raw = _csm_kernel(
        grid,
        origin[0],
        origin[1],
        resolution,
        p_min,
        np.ascontiguousarray(points),
        initial[0],
        initial[1],
        initial[2],
        n_ang,
        step,
        n_lin,
    )
    da = np.abs(np.arange(-n_ang, n_ang + 1) * step)[:, None, None]
    lin = np.arange(-n_lin, n_lin + 1) * resolution
    t = np.hypot(lin[None, :, None], lin[None, None, :]) * translation_cost
    sc = raw * np.exp(-((t + da * rotation_cost) ** 2))
    a0, j0, k0 = np.unravel_index(int(np.argmax(sc)), sc.shape)
    a, j, k = int(a0), int(j0), int(k0)
    if yaw_margin > 0.0 and n_ang > 0:
        per_angle = sc.reshape(sc.shape[0], -1).max(axis=1)
        near = np.flatnonzero(per_angle * (1.0 + yaw_margin) >= sc[a, j, k])
        a = int(near[np.argmin(np.abs(near - n_ang))])
        j0, k0 = np.unravel_index(int(np.argmax(sc[a])), sc[a].shape)
        j, k = int(j0), int(k0)
    free_yaw = None
    if free_rotation_cost is not None:
        free = (
            sc
            if free_rotation_cost == rotation_cost
            else raw * np.exp(-((t + da * free_rotation_cost) ** 2))
        )
        per = free.reshape(free.shape[0], -1).max(axis=1)
        af = int(np.argmax(per))
        off = 0.0
        if 0 < af < len(per) - 1:  # sub-step: the vertex of the parabola through 3 angles
            den = per[af - 1] - 2.0 * per[af] + per[af + 1]
            if den < 0.0:
                off = float(np.clip(0.5 * (per[af - 1] - per[af + 1]) / den, -0.5, 0.5))
        free_yaw = initial[2] + (af - n_ang + off) * step
    _, jr, kr = np.unravel_index(int(np.argmax(raw)), raw.shape)
    edge = n_lin > 0 and (int(jr) in (0, 2 * n_lin) or int(kr) in (0, 2 * n_lin))
    return MatchResult(
        initial[0] + (int(k) - n_lin) * resolution,
        initial[1] + (int(j) - n_lin) * resolution,
        initial[2] + (int(a) - n_ang) * step,
        float(sc[a, j, k]),
        free_yaw=free_yaw,
        raw_score=float(raw[a, j, k]),
        at_edge=bool(edge),
    )


# ----------------------------------------------------------------------------------------------
# Bicubic refinement


@nb.njit(cache=True, nogil=True, inline="always")
def _cr_weights(t: float) -> tuple[float, float, float, float, float, float, float, float]:
    """Catmull-Rom weights and their derivatives for fractional offset t in [0, 1)."""
    t2 = t * t
    t3 = t2 * t
    w0 = 0.5 * (-t3 + 2 * t2 - t)
    w1 = 0.5 * (3 * t3 - 5 * t2 + 2)
    w2 = 0.5 * (-3 * t3 + 4 * t2 + t)
    w3 = 0.5 * (t3 - t2)
    d0 = 0.5 * (-3 * t2 + 4 * t - 1)
    d1 = 0.5 * (9 * t2 - 10 * t)
    d2 = 0.5 * (-9 * t2 + 8 * t + 1)
    d3 = 0.5 * (3 * t2 - 2 * t)
    return w0, w1, w2, w3, d0, d1, d2, d3


@nb.njit(cache=True, nogil=True)
def _bicubic(grid: F32Array, pmin: float, u: float, v: float) -> tuple[float, float, float]:
    """Value and gradient (d/du, d/dv) at continuous centre coordinates (u, v) (cells)."""
    H, W = grid.shape
    fu = math.floor(u)
    fv = math.floor(v)
    iu = int(fu)
    iv = int(fv)
    a0, a1, a2, a3, da0, da1, da2, da3 = _cr_weights(u - fu)
    b0, b1, b2, b3, db0, db1, db2, db3 = _cr_weights(v - fv)
    wa = (a0, a1, a2, a3)
    dwa = (da0, da1, da2, da3)
    wb = (b0, b1, b2, b3)
    dwb = (db0, db1, db2, db3)
    val = 0.0
    gu = 0.0
    gv = 0.0
    for j in range(4):
        y = iv - 1 + j
        rowv = 0.0
        rowd = 0.0
        for i in range(4):
            x = iu - 1 + i
            if x >= 0 and x < W and y >= 0 and y < H:
                p = grid[y, x]
                p = max(p, pmin)
            else:
                p = pmin
            rowv += wa[i] * p
            rowd += dwa[i] * p
        val += wb[j] * rowv
        gu += wb[j] * rowd
        gv += dwb[j] * rowv
    return val, gu, gv


@nb.njit(cache=True, nogil=True)
def _cost(
    grid: F32Array,
    x0: float,
    y0: float,
    res: float,
    pmin: float,
    pts: FloatArray,
    xx: FloatArray,
    init: FloatArray,
    target: FloatArray,
    wp: float,
    w_t: float,
    w_r: float,
) -> float:
    n = pts.shape[0]
    c = math.cos(xx[2])
    s = math.sin(xx[2])
    acc = 0.0
    for i in range(n):
        px = c * pts[i, 0] - s * pts[i, 1] + xx[0]
        py = s * pts[i, 0] + c * pts[i, 1] + xx[1]
        val, _, _ = _bicubic(grid, pmin, (px - x0) / res - 0.5, (py - y0) / res - 0.5)
        r = wp * (1.0 - val)
        acc += r * r
    rx = w_t * (xx[0] - target[0])
    ry = w_t * (xx[1] - target[1])
    rt = w_r * (xx[2] - target[2])
    return acc + rx * rx + ry * ry + rt * rt


@nb.njit(cache=True, nogil=True)
def _refine_kernel(
    grid: F32Array,
    x0: float,
    y0: float,
    res: float,
    pmin: float,
    pts: FloatArray,
    init: FloatArray,
    target: FloatArray,
    w_occ: float,
    w_t: float,
    w_r: float,
    max_iter: int,
) -> FloatArray:
    """LM on (x, y, yaw). Returns [x, y, yaw, cost, mean_prob]."""
    n = pts.shape[0]
    wp = w_occ / math.sqrt(max(n, 1))
    x = init.copy()
    lam = 1e-3

    cur = _cost(grid, x0, y0, res, pmin, pts, x, init, target, wp, w_t, w_r)
    for _ in range(max_iter):
        c = math.cos(x[2])
        s = math.sin(x[2])
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        g0 = g1 = g2 = 0.0
        for i in range(n):
            qx = c * pts[i, 0] - s * pts[i, 1]
            qy = s * pts[i, 0] + c * pts[i, 1]
            val, gu, gv = _bicubic(
                grid, pmin, (qx + x[0] - x0) / res - 0.5, (qy + x[1] - y0) / res - 0.5
            )
            r = wp * (1.0 - val)
            # d r / d(x, y, yaw); d(px)/dyaw = -qy, d(py)/dyaw = qx
            j0 = -wp * gu / res
            j1 = -wp * gv / res
            j2 = -wp * (gu * (-qy) + gv * qx) / res
            a00 += j0 * j0
            a01 += j0 * j1
            a02 += j0 * j2
            a11 += j1 * j1
            a12 += j1 * j2
            a22 += j2 * j2
            g0 += j0 * r
            g1 += j1 * r
            g2 += j2 * r
        a00 += w_t * w_t
        a11 += w_t * w_t
        a22 += w_r * w_r
        g0 += w_t * w_t * (x[0] - target[0])
        g1 += w_t * w_t * (x[1] - target[1])
        g2 += w_r * w_r * (x[2] - target[2])
        improved = False
        for _t in range(8):
            b00 = a00 * (1 + lam)
            b11 = a11 * (1 + lam)
            b22 = a22 * (1 + lam)
            # solve [[b00 a01 a02] [a01 b11 a12] [a02 a12 b22]] d = -g (Cramer's rule)
            det = (
                b00 * (b11 * b22 - a12 * a12)
                - a01 * (a01 * b22 - a12 * a02)
                + a02 * (a01 * a12 - b11 * a02)
            )
            if abs(det) < 1e-300:
                lam *= 10
                continue
            r0 = -g0
            r1 = -g1
            r2 = -g2
            d0 = (
                r0 * (b11 * b22 - a12 * a12)
                - a01 * (r1 * b22 - a12 * r2)
                + a02 * (r1 * a12 - b11 * r2)
            ) / det
            d1 = (
                b00 * (r1 * b22 - a12 * r2)
                - r0 * (a01 * b22 - a12 * a02)
                + a02 * (a01 * r2 - r1 * a02)
            ) / det
            d2 = (
                b00 * (b11 * r2 - r1 * a12)
                - a01 * (a01 * r2 - r1 * a02)
                + r0 * (a01 * a12 - b11 * a02)
            ) / det
            cand = np.array([x[0] + d0, x[1] + d1, x[2] + d2])
            cc = _cost(grid, x0, y0, res, pmin, pts, cand, init, target, wp, w_t, w_r)
            if cc < cur:
                x = cand
                step = abs(d0) + abs(d1) + abs(d2)
                cur = cc
                lam = max(lam * 0.3, 1e-7)
                improved = True
                if step < 1e-7:
                    improved = False
                break
            lam *= 10
        if not improved:
            break
    c = math.cos(x[2])
    s = math.sin(x[2])
    acc = 0.0
    h = np.zeros(6)
    for i in range(n):
        qx = c * pts[i, 0] - s * pts[i, 1]
        qy = s * pts[i, 0] + c * pts[i, 1]
        val, gu, gv = _bicubic(
            grid, pmin, (qx + x[0] - x0) / res - 0.5, (qy + x[1] - y0) / res - 0.5
        )
        acc += val
        j0 = -wp * gu / res
        j1 = -wp * gv / res
        j2 = -wp * (gu * (-qy) + gv * qx) / res
        h[0] += j0 * j0
        h[1] += j0 * j1
        h[2] += j0 * j2
        h[3] += j1 * j1
        h[4] += j1 * j2
        h[5] += j2 * j2
    out = np.empty(11)
    out[0] = x[0]
    out[1] = x[1]
    out[2] = x[2]
    out[3] = cur
    out[4] = acc / max(n, 1)
    out[5:11] = h
    return out


def refine_pose(
    grid: F32Array,
    origin: tuple[float, float],
    resolution: float,
    points: FloatArray,
    initial: tuple[float, float, float],
    target: tuple[float, float] | None = None,
    occupied_weight: float = 1.0,
    translation_weight: float = 10.0,
    rotation_weight: float = 40.0,
    max_iterations: int = 20,
    p_min: float = 0.1,
    target_yaw: float | None = None,
) -> MatchResult:
    """Refine a pose by least squares on the bicubic grid (Cartographer's Ceres cost).

    Residuals: ``occupied_weight / sqrt(N) * (1 - p(T q_i))`` per point, ``translation_weight *
    (t - target)`` and ``rotation_weight * (yaw - target_yaw)``. ``target`` and ``target_yaw``
    default to the initial pose.
    """
    t2 = target if target is not None else initial[:2]
    tgt = np.array(
        [t2[0], t2[1], initial[2] if target_yaw is None else target_yaw], dtype=np.float64
    )
    out = _refine_kernel(
        grid,
        origin[0],
        origin[1],
        resolution,
        p_min,
        np.ascontiguousarray(points, dtype=np.float64),
        np.array(initial, dtype=np.float64),
        tgt,
        occupied_weight,
        translation_weight,
        rotation_weight,
        max_iterations,
    )
    info = (
        float(out[5]),
        float(out[6]),
        float(out[7]),
        float(out[8]),
        float(out[9]),
        float(out[10]),
    )
    return MatchResult(float(out[0]), float(out[1]), float(out[2]), float(out[4]), info)


@nb.njit(cache=True, nogil=True)
def _score_kernel(
    grid: F32Array,
    x0: float,
    y0: float,
    res: float,
    pmin: float,
    pts: FloatArray,
    px: float,
    py: float,
    pyaw: float,
) -> float:
    H, W = grid.shape
    c = math.cos(pyaw)
    s = math.sin(pyaw)
    acc = 0.0
    n = pts.shape[0]
    for i in range(n):
        u = int(math.floor((c * pts[i, 0] - s * pts[i, 1] + px - x0) / res))
        v = int(math.floor((s * pts[i, 0] + c * pts[i, 1] + py - y0) / res))
        if u >= 0 and u < W and v >= 0 and v < H:
            p = grid[v, u]
            acc += p if p > pmin else pmin
        else:
            acc += pmin
    return acc / max(n, 1)


@nb.njit(cache=True, nogil=True)
def _point_scores_kernel(
    grid: F32Array,
    x0: float,
    y0: float,
    res: float,
    pmin: float,
    pts: FloatArray,
    px: float,
    py: float,
    pyaw: float,
) -> FloatArray:
    H, W = grid.shape
    c = math.cos(pyaw)
    s = math.sin(pyaw)
    n = pts.shape[0]
    out = np.empty(n)
    for i in range(n):
        u = int(math.floor((c * pts[i, 0] - s * pts[i, 1] + px - x0) / res))
        v = int(math.floor((s * pts[i, 0] + c * pts[i, 1] + py - y0) / res))
        p = pmin
        if u >= 0 and u < W and v >= 0 and v < H:
            p = max(grid[v, u], pmin)
        out[i] = p
    return out


def point_scores(
    grid: F32Array,
    origin: tuple[float, float],
    resolution: float,
    points: FloatArray,
    pose: tuple[float, float, float],
    p_min: float = 0.1,
) -> FloatArray:
    """Cell probability under each point placed at ``pose`` (nearest cell; unknown = p_min)."""
    return _point_scores_kernel(
        grid,
        origin[0],
        origin[1],
        resolution,
        p_min,
        np.ascontiguousarray(points, dtype=np.float64),
        *pose,
    )


def paired_z(
    grid: F32Array,
    origin: tuple[float, float],
    resolution: float,
    points: FloatArray,
    better: tuple[float, float, float],
    other: tuple[float, float, float],
    p_min: float = 0.1,
) -> float:
    """How many standard errors the points fit ``better`` over ``other``: a paired test.

    Each point's cell probability at ``better`` minus at ``other``; the mean difference over
    its standard error, the sample size being the distinct cells the points occupy at the grid's
    resolution (so a denser laser does not count one wall twice). 0 when they fit alike.
    """
    pb = point_scores(grid, origin, resolution, points, better, p_min)
    po = point_scores(grid, origin, resolution, points, other, p_min)
    d = pb - po
    sd = float(d.std())
    if sd <= 0.0:
        return 0.0
    cells = np.unique(np.floor(points / resolution).astype(np.int64), axis=0).shape[0]
    return float(d.mean()) / sd * math.sqrt(max(cells - 1, 1))


def score_pose(
    grid: F32Array,
    origin: tuple[float, float],
    resolution: float,
    points: FloatArray,
    pose: tuple[float, float, float],
    p_min: float = 0.1,
) -> float:
    """Mean cell probability of the points placed at ``pose`` (nearest cell)."""
    return float(
        _score_kernel(
            grid,
            origin[0],
            origin[1],
            resolution,
            p_min,
            np.ascontiguousarray(points, dtype=np.float64),
            *pose,
        )
    )


# ----------------------------------------------------------------------------------------------
# Branch and bound


@nb.njit(cache=True, nogil=True)
def _precompute_kernel(grid: F32Array, pmin: float, depth: int) -> U8Array:
    H, W = grid.shape
    P = (1 << (depth - 1)) - 1
    Hp = H + P
    Wp = W + P
    qmin = np.uint8(min(255, int(math.ceil(pmin * 255.0))))
    out = np.empty((depth, Hp, Wp), dtype=np.uint8)
    out[0, :, :] = qmin
    for y in range(H):
        for x in range(W):
            p = grid[y, x]
            p = max(p, pmin)
            out[0, y + P, x + P] = np.uint8(min(255, int(math.ceil(p * 255.0 - 1e-6))))
    tmp = np.empty((Hp, Wp), dtype=np.uint8)
    for h in range(1, depth):
        s = 1 << (h - 1)
        for y in range(Hp):
            for x in range(Wp):
                a = out[h - 1, y, x]
                if x + s < Wp:
                    b = out[h - 1, y, x + s]
                    a = max(a, b)
                elif qmin > a:
                    a = qmin
                tmp[y, x] = a
        for y in range(Hp):
            for x in range(Wp):
                a = tmp[y, x]
                if y + s < Hp:
                    b = tmp[y + s, x]
                    a = max(a, b)
                elif qmin > a:
                    a = qmin
                out[h, y, x] = a
    return out


@dataclass(frozen=True)
class PrecomputedGrids:
    """Max-pooled grids for branch-and-bound: ``stack[h, y + pad, x + pad]`` = max over the
    2^h x 2^h box of cells starting at (x, y), quantised to uint8 (ceil(p * 255))."""

    stack: U8Array
    origin: tuple[float, float]
    resolution: float
    pad: int
    p_min: float

    @property
    def depth(self) -> int:
        """Levels in the stack (the coarsest box is 2^(depth - 1) cells wide)."""
        return int(self.stack.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes the stack holds."""
        return int(self.stack.nbytes)


def precompute_grids(
    grid: F32Array,
    origin: tuple[float, float],
    resolution: float,
    depth: int = 7,
    p_min: float = 0.1,
) -> PrecomputedGrids:
    """Build the branch-and-bound pyramid of a finished submap (O(cells) per level)."""
    stack = _precompute_kernel(np.ascontiguousarray(grid, dtype=np.float32), p_min, depth)
    return PrecomputedGrids(stack, origin, resolution, (1 << (depth - 1)) - 1, p_min)


@nb.njit(cache=True, nogil=True)
def _bnb_kernel(
    stack: U8Array,
    pad: int,
    x0: float,
    y0: float,
    res: float,
    pts: FloatArray,
    cx: float,
    cy: float,
    cyaw: float,
    n_ang: int,
    dang: float,
    wx: int,
    min_score: float,
    ex: int,
    ey: int,
    er2: int,
) -> FloatArray:
    """Returns [found, x, y, yaw, score]. Translations (in cells from the centre) within
    sqrt(er2) of (ex, ey) are excluded when er2 >= 0."""
    depth, Hp, Wp = stack.shape
    n = pts.shape[0]
    na = 2 * n_ang + 1
    qmin = stack[0, 0, 0]
    # discretised scans: integer cells of each point at each angle (translation = index shift)
    ix = np.empty((na, n), dtype=np.int64)
    iy = np.empty((na, n), dtype=np.int64)
    for a in range(na):
        th = cyaw + (a - n_ang) * dang
        c = math.cos(th)
        s = math.sin(th)
        for i in range(n):
            ix[a, i] = int(math.floor((c * pts[i, 0] - s * pts[i, 1] + cx - x0) / res)) + pad
            iy[a, i] = int(math.floor((s * pts[i, 0] + c * pts[i, 1] + cy - y0) / res)) + pad
    norm = 1.0 / (255.0 * max(n, 1))
    top = depth - 1
    step = 1 << top
    ncx = (2 * wx) // step + 1
    ncand = na * ncx * ncx
    cap = ncand + 8 * depth + 16
    sa = np.empty(cap, dtype=np.int64)
    sx = np.empty(cap, dtype=np.int64)
    sy = np.empty(cap, dtype=np.int64)
    sh = np.empty(cap, dtype=np.int64)
    sb = np.empty(cap, dtype=np.float64)
    # coarsest level: every candidate, sorted ascending so the best is popped first
    cb = np.empty(ncand, dtype=np.float64)
    ca = np.empty(ncand, dtype=np.int64)
    cxo = np.empty(ncand, dtype=np.int64)
    cyo = np.empty(ncand, dtype=np.int64)
    m = 0
    for a in range(na):
        for jy in range(ncx):
            dy = -wx + jy * step
            for jx in range(ncx):
                dx = -wx + jx * step
                acc = 0
                for i in range(n):
                    u = ix[a, i] + dx
                    v = iy[a, i] + dy
                    if u >= 0 and u < Wp and v >= 0 and v < Hp:
                        acc += stack[top, v, u]
                    else:
                        acc += qmin
                cb[m] = acc * norm
                ca[m] = a
                cxo[m] = dx
                cyo[m] = dy
                m += 1
    order = np.argsort(cb)
    sp = 0
    for q in range(ncand):
        k = order[q]
        if cb[k] > min_score:
            sa[sp] = ca[k]
            sx[sp] = cxo[k]
            sy[sp] = cyo[k]
            sh[sp] = top
            sb[sp] = cb[k]
            sp += 1
    best = min_score
    ba = -1
    bx = 0
    by = 0
    chb = np.empty(4, dtype=np.float64)
    chx = np.empty(4, dtype=np.int64)
    chy = np.empty(4, dtype=np.int64)
    while sp > 0:
        sp -= 1
        a = sa[sp]
        dx = sx[sp]
        dy = sy[sp]
        h = sh[sp]
        b = sb[sp]
        if b <= best:
            continue
        if er2 >= 0:
            # skip a box of candidates that lies wholly inside the excluded disk
            sz = (1 << h) - 1
            fx = max(abs(dx - ex), abs(dx + sz - ex))
            fy = max(abs(dy - ey), abs(dy + sz - ey))
            if fx * fx + fy * fy <= er2:
                continue
        if h == 0:
            best = b
            ba = a
            bx = dx
            by = dy
            continue
        hh = h - 1
        s = 1 << hh
        nc = 0
        for oy in range(2):
            for ox in range(2):
                ex = dx + ox * s
                ey = dy + oy * s
                if ex > wx or ey > wx:
                    continue
                acc = 0
                for i in range(n):
                    u = ix[a, i] + ex
                    v = iy[a, i] + ey
                    if u >= 0 and u < Wp and v >= 0 and v < Hp:
                        acc += stack[hh, v, u]
                    else:
                        acc += qmin
                chb[nc] = acc * norm
                chx[nc] = ex
                chy[nc] = ey
                nc += 1
        # push ascending so the best child is popped first
        for _ in range(nc):
            lo = 0
            for t in range(1, nc):
                if chb[t] < chb[lo]:
                    lo = t
            if chb[lo] > best:
                sa[sp] = a
                sx[sp] = chx[lo]
                sy[sp] = chy[lo]
                sh[sp] = hh
                sb[sp] = chb[lo]
                sp += 1
            chb[lo] = 1e9
    out = np.zeros(5)
    if ba >= 0:
        out[0] = 1.0
        out[1] = cx + bx * res
        out[2] = cy + by * res
        out[3] = cyaw + (ba - n_ang) * dang
        out[4] = best
    return out


def _exclusion(
    exclude: tuple[float, float, float] | None,
    initial: tuple[float, float, float],
    resolution: float,
) -> tuple[int, int, int]:
    if exclude is None:
        return 0, 0, -1
    ex = int(round((exclude[0] - initial[0]) / resolution))
    ey = int(round((exclude[1] - initial[1]) / resolution))
    r = exclude[2] / resolution
    return ex, ey, int(math.floor(r * r))


def branch_and_bound(
    pre: PrecomputedGrids,
    points: FloatArray,
    initial: tuple[float, float, float],
    linear_window: float,
    angular_window: float,
    min_score: float,
    angle_step: float | None = None,
    exclude: tuple[float, float, float] | None = None,
) -> MatchResult | None:
    """Best pose within ``initial`` +- windows whose score exceeds ``min_score``, else None.

    Exact: returns the same optimum as an exhaustive search on the level-0 (uint8) grid.
    ``exclude`` = (x, y, radius): poses whose translation lies within ``radius`` of (x, y)
    (submap frame, metres) are not candidates (the search for a second, distinct match).
    """
    step = angle_step if angle_step is not None else angular_step(points, pre.resolution)
    n_ang = max(0, math.ceil(angular_window / step))
    wx = max(0, math.ceil(linear_window / pre.resolution))
    out = _bnb_kernel(
        pre.stack,
        pre.pad,
        pre.origin[0],
        pre.origin[1],
        pre.resolution,
        np.ascontiguousarray(points, dtype=np.float64),
        initial[0],
        initial[1],
        initial[2],
        n_ang,
        step,
        wx,
        min_score,
        *_exclusion(exclude, initial, pre.resolution),
    )
    if out[0] == 0.0:
        return None
    return MatchResult(float(out[1]), float(out[2]), float(out[3]), float(out[4]))
