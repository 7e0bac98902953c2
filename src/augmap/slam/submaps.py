"""Submaps: local probability grids built from matched scans (Cartographer's ``Submap2D``).

A submap's grid is axis-aligned in the local SLAM frame with its corner at ``origin`` (x0, y0);
values are float32 probabilities with 0 meaning never observed. A scan updates each cell at most
once (hits first, then the misses along each ray, a hit winning over a miss in the same scan):
odds are multiplied by ``odds(p_hit)`` or ``odds(p_miss)`` and clamped to [p_min, p_max]; a cell's
first observation is set to p_hit / p_miss directly (Hess et al. 2016 eq. 2). The grid grows in
chunks when a scan reaches past its border.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from augmap.geometry import Pose2
from augmap.grid.raytrace import trace_into
from augmap.slam.matching import PrecomputedGrids, precompute_grids
from augmap.typing import F32Array, FloatArray, I32Array


@dataclass(frozen=True, slots=True)
class ProbabilityParams:
    """Hit/miss model of submap grids (Cartographer's defaults)."""

    p_hit: float = 0.55
    p_miss: float = 0.49
    p_min: float = 0.1
    p_max: float = 0.9


@nb.njit(cache=True, nogil=True)
def _update(p: float, odds_f: float, first: float, pmin: float, pmax: float) -> float:
    if p <= 0.0:
        return first
    o = p / (1.0 - p) * odds_f
    q = o / (1.0 + o)
    if q < pmin:
        return pmin
    if q > pmax:
        return pmax
    return q


@nb.njit(cache=True, nogil=True)
def _insert_kernel(
    grid: F32Array,
    stamp: I32Array,
    sid: int,
    x0: float,
    y0: float,
    res: float,
    ox: float,
    oy: float,
    hits: FloatArray,
    frees: FloatArray,
    p_hit: float,
    p_miss: float,
    pmin: float,
    pmax: float,
) -> int:
    """Insert one scan (points in the grid's frame, metres). Returns the number of cell updates."""
    H, W = grid.shape
    oh = p_hit / (1.0 - p_hit)
    om = p_miss / (1.0 - p_miss)
    n_up = 0
    for i in range(hits.shape[0]):
        u = int(math.floor((hits[i, 0] - x0) / res))
        v = int(math.floor((hits[i, 1] - y0) / res))
        if u >= 0 and u < W and v >= 0 and v < H and stamp[v, u] != sid:
            stamp[v, u] = sid
            grid[v, u] = _update(grid[v, u], oh, p_hit, pmin, pmax)
            n_up += 1
    gx0 = (ox - x0) / res
    gy0 = (oy - y0) / res
    nh = hits.shape[0]
    cells_x = np.empty(W + H + 3, np.int64)
    cells_y = np.empty(W + H + 3, np.int64)
    for k in range(nh + frees.shape[0]):
        if k < nh:
            ex = (hits[k, 0] - x0) / res
            ey = (hits[k, 1] - y0) / res
            include_end = False
        else:
            ex = (frees[k - nh, 0] - x0) / res
            ey = (frees[k - nh, 1] - y0) / res
            include_end = True
        # the cells from the sensor to the end point (the grid's one traversal); a hit's own
        # cell is not cleared, the end cell of a free ray (no return: max range) is
        n, ends_inside = trace_into(gx0, gy0, ex, ey, W, H, cells_x, cells_y)
        if ends_inside and not include_end:
            n -= 1
        for j in range(n):
            cx = cells_x[j]
            cy = cells_y[j]
            if stamp[cy, cx] != sid:
                stamp[cy, cx] = sid
                grid[cy, cx] = _update(grid[cy, cx], om, p_miss, pmin, pmax)
                n_up += 1
    return n_up


class Submap:
    """A growing local probability grid plus its life-cycle state.

    Attributes:
        index: submap id (0, 1, ...).
        local_pose: pose of the submap frame in the local SLAM frame (translation of the first
            scan, yaw 0: the grid is axis-aligned in the local frame).
        num_scans: scans inserted so far.
        finished: no more insertions; the branch-and-bound pyramid exists.
    """

    GROW_MARGIN = 4.0  # metres added beyond a scan's extent when the grid must grow

    def __init__(
        self,
        index: int,
        local_pose: Pose2,
        resolution: float,
        params: ProbabilityParams | None = None,
        initial_extent: float = 8.0,
    ) -> None:
        self.index = index
        self.local_pose = Pose2(local_pose.x, local_pose.y, 0.0)
        self.resolution = float(resolution)
        self.params = params or ProbabilityParams()
        n = max(8, int(math.ceil(2 * initial_extent / resolution)))
        # grid frame = submap frame; corner so the submap origin sits at the centre
        self.origin: tuple[float, float] = (-n * resolution / 2.0, -n * resolution / 2.0)
        self.grid: F32Array = np.zeros((n, n), dtype=np.float32)
        self._stamp: I32Array | None = np.zeros((n, n), dtype=np.int32)
        self.num_scans = 0
        self.node_ids: list[int] = []
        self.finished = False
        self.precomputed: PrecomputedGrids | None = None

    # -- geometry ------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.grid.shape[0]), int(self.grid.shape[1]))

    def bbox(self) -> tuple[float, float, float, float]:
        """Extent of the grid in the submap frame (xmin, ymin, xmax, ymax)."""
        h, w = self.shape
        x0, y0 = self.origin
        return (x0, y0, x0 + w * self.resolution, y0 + h * self.resolution)

    def _ensure(self, xy: FloatArray) -> None:
        if xy.size == 0:
            return
        xmin, ymin = xy.min(axis=0)
        xmax, ymax = xy.max(axis=0)
        bx0, by0, bx1, by1 = self.bbox()
        if xmin >= bx0 and ymin >= by0 and xmax < bx1 and ymax < by1:
            return
        r = self.resolution
        m = self.GROW_MARGIN
        lo_x = math.floor((min(xmin - m, bx0) - self.origin[0]) / r) if xmin < bx0 else 0
        lo_y = math.floor((min(ymin - m, by0) - self.origin[1]) / r) if ymin < by0 else 0
        h, w = self.shape
        hi_x = math.ceil((xmax + m - self.origin[0]) / r) if xmax >= bx1 else w
        hi_y = math.ceil((ymax + m - self.origin[1]) / r) if ymax >= by1 else h
        nw, nh = hi_x - lo_x, hi_y - lo_y
        g = np.zeros((nh, nw), dtype=np.float32)
        g[-lo_y : -lo_y + h, -lo_x : -lo_x + w] = self.grid
        st = np.zeros((nh, nw), dtype=np.int32)
        if self._stamp is not None:
            st[-lo_y : -lo_y + h, -lo_x : -lo_x + w] = self._stamp
        self.grid, self._stamp = g, st
        self.origin = (self.origin[0] + lo_x * r, self.origin[1] + lo_y * r)

    # -- updates ---------------------------------------------------------------------------------
    def insert(
        self,
        pose: Pose2,
        hits: FloatArray,
        frees: FloatArray,
        sensor: tuple[float, float],
        scan_id: int,
    ) -> int:
        """Insert a scan whose points are given in the robot frame.

        Args:
            pose: the robot's pose in the submap frame.
            hits: (N, 2) returns in the robot frame (occupied ends, free rays before them).
            frees: (M, 2) no-return ray ends in the robot frame (free along, nothing marked).
            sensor: the laser's position in the robot frame (where the rays start).
            scan_id: a positive id unique to this scan (cells update once per id).
        """
        if self.finished or self._stamp is None:
            raise RuntimeError(f"submap {self.index} is finished")
        h = pose.apply(hits) if len(hits) else np.zeros((0, 2))
        f = pose.apply(frees) if len(frees) else np.zeros((0, 2))
        o = pose.apply(np.asarray(sensor, dtype=np.float64).reshape(1, 2))[0]
        self._ensure(np.concatenate([h, f, o[None, :]]))
        p = self.params
        n = int(
            _insert_kernel(
                self.grid,
                self._stamp,
                int(scan_id),
                self.origin[0],
                self.origin[1],
                self.resolution,
                float(o[0]),
                float(o[1]),
                np.ascontiguousarray(h),
                np.ascontiguousarray(f),
                p.p_hit,
                p.p_miss,
                p.p_min,
                p.p_max,
            )
        )
        self.num_scans += 1
        return n

    def finish(self, depth: int = 7) -> None:
        """Crop to the observed cells, drop the stamp array and build the BnB pyramid."""
        if self.finished:
            return
        obs = np.nonzero(self.grid > 0)
        if len(obs[0]):
            y0, y1 = int(obs[0].min()), int(obs[0].max()) + 1
            x0, x1 = int(obs[1].min()), int(obs[1].max()) + 1
            self.grid = np.ascontiguousarray(self.grid[y0:y1, x0:x1])
            r = self.resolution
            self.origin = (self.origin[0] + x0 * r, self.origin[1] + y0 * r)
        self._stamp = None
        self.finished = True
        self.precomputed = precompute_grids(
            self.grid, self.origin, self.resolution, depth, self.params.p_min
        )

    @property
    def nbytes(self) -> int:
        n = self.grid.nbytes
        if self._stamp is not None:
            n += self._stamp.nbytes
        if self.precomputed is not None:
            n += self.precomputed.nbytes
        return int(n)
