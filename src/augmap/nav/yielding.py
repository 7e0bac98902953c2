"""Giving way: a robot that stands in a person's or a vehicle's way moves out of it.

A robot that pauses in a doorway, a corridor or an aisle while someone comes through blocks
them; waiting longer does not help, since they are waiting for the robot. A robot that gives
way leaves the lane the other one is about to use and waits beside it, as people do.

- :class:`Mover`: a tracked body the robot must let through (position, velocity, radius and
  the direction it is heading to; a body that stopped keeps the direction it last moved in, or
  faces the robot).
- :func:`lane`: the strip a mover is about to sweep: from where it is, ``horizon_s`` seconds
  ahead along its heading (at least ``min_reach`` metres), as wide as its body plus the robot
  plus a margin.
- :func:`in_the_way`: the movers whose lane the robot stands in, nearer than
  ``trigger_distance``, who cannot get past it (a vehicle, or a person where the way beside
  the robot is too narrow: a doorway, a corridor, an aisle; :func:`passing_room`).
- :func:`yield_spot`: where to wait: the cell nearest to the robot *by travel through known
  free space* (Dijkstra on the costmap: unknown and lethal cells are never entered) that lies
  outside every mover's lane and body, preferring open cells to tight ones. None when there is
  no such cell within ``search_radius``: the robot then stays where it is.

The simulator's patrol (:mod:`augmap.sim.patrol`) plans a path to the spot with A* on the
same costmap (never into unknown space), drives there, waits until the lane is clear and
replans from there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from augmap.grid.spec import GridSpec

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Mover:
    """A moving body (map frame): centre, velocity (m/s), body radius (m), heading (rad)."""

    xy: tuple[float, float]
    velocity: tuple[float, float]
    radius: float
    heading: float


@dataclass(frozen=True)
class YieldConfig:
    """Distances in metres, times in seconds.

    Attributes:
        horizon_s: how far ahead a mover's lane reaches, in time at its speed.
        min_reach: ... and at least this far (a person who stopped in front of the robot).
        margin: clearance kept between the robot and a lane's edge.
        step_out: the place to wait lies this much farther out of the lane than its edge,
            so that the robot is clearly out of it, not on the edge.
        swerve_radius: movers smaller than this are people, who step around a robot where
            there is room; larger ones are vehicles, which do not.
        pass_margin: the room a person needs beside the robot beyond their body's width.
        trigger_distance: only movers nearer than this make the robot give way.
        search_radius: the robot looks for a place to wait within this travel distance.
        cost_weight: preference for open cells (``1 + w * cost / 252`` per metre travelled).
        lethal_cost: cells at or above this cost are not entered (253: the robot's footprint
            would touch an obstacle; 255, unknown, is above it).
    """

    horizon_s: float = 4.0
    min_reach: float = 2.5
    margin: float = 0.25
    step_out: float = 0.25
    swerve_radius: float = 0.4
    pass_margin: float = 0.3
    trigger_distance: float = 3.5
    search_radius: float = 4.0
    cost_weight: float = 3.0
    lethal_cost: int = 253


def lane(m: Mover, robot_radius: float, cfg: YieldConfig) -> tuple[FloatArray, FloatArray, float]:
    """(start, end, half width) of the strip the mover is about to sweep."""
    speed = math.hypot(*m.velocity)
    reach = max(cfg.min_reach, speed * cfg.horizon_s)
    p = np.asarray(m.xy, dtype=np.float64)
    d = np.array([math.cos(m.heading), math.sin(m.heading)])
    return p, p + reach * d, m.radius + robot_radius + cfg.margin


def _segment_distance(pts: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    ab = b - a
    t = np.clip(((pts - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.asarray(np.hypot(*(pts - (a + t[:, None] * ab)).T))


def in_the_way(
    robot_xy: Sequence[float],
    robot_radius: float,
    movers: Sequence[Mover],
    cfg: YieldConfig,
    costmap: npt.ArrayLike | None = None,
    spec: GridSpec | None = None,
) -> list[int]:
    """Indices of the movers whose lane the robot stands in (nearer than trigger_distance)
    and who cannot get past it.

    With a costmap, a person (radius below ``swerve_radius``) whose way beside the robot is
    wide enough to walk around it (``2 * radius + pass_margin`` between the robot and the
    nearest obstacle, on either side across the lane) is not blocked: people step around a
    robot standing in the open. A vehicle does not swerve: it is blocked whenever the robot
    is in its lane.
    """
    r = np.asarray(robot_xy, dtype=np.float64).reshape(1, 2)
    out = []
    for k, m in enumerate(movers):
        if math.hypot(m.xy[0] - r[0, 0], m.xy[1] - r[0, 1]) > cfg.trigger_distance:
            continue
        a, b, hw = lane(m, robot_radius, cfg)
        if float(_segment_distance(r, a, b)[0]) >= hw:
            continue
        if costmap is not None and spec is not None and m.radius < cfg.swerve_radius:
            room = passing_room(costmap, spec, (float(r[0, 0]), float(r[0, 1])), m.heading)
            if max(room) - robot_radius >= 2 * m.radius + cfg.pass_margin:
                continue
        out.append(k)
    return out


def passing_room(
    costmap: npt.ArrayLike,
    spec: GridSpec,
    xy: tuple[float, float],
    heading: float,
    reach: float = 3.0,
    lethal: int = 254,
) -> tuple[float, float]:
    """Free distance (m) from a point to the nearest obstacle (or unknown) on its left and its
    right, across a lane running along ``heading``."""
    cost = np.asarray(costmap)
    res = spec.resolution
    steps = np.arange(1, int(reach / res) + 1) * res
    out = []
    for side in (1.0, -1.0):
        nx, ny = -math.sin(heading) * side, math.cos(heading) * side
        pts = np.stack([xy[0] + steps * nx, xy[1] + steps * ny], axis=1)
        cells = spec.world_to_cell(pts)
        inside = spec.contains(cells)
        blocked = ~inside
        blocked[inside] = cost[cells[inside, 1], cells[inside, 0]] >= lethal
        k = int(np.argmax(blocked)) if blocked.any() else len(steps)
        out.append(float(steps[k - 1]) if k > 0 else 0.0)
    return out[0], out[1]


def yield_spot(
    costmap: npt.ArrayLike,
    spec: GridSpec,
    robot_xy: Sequence[float],
    robot_radius: float,
    movers: Sequence[Mover],
    cfg: YieldConfig | None = None,
) -> tuple[tuple[float, float], float] | None:
    """The place to wait out of every mover's way: ((x, y), travel distance in m), or None.

    The travel distance is measured through cells below ``lethal_cost`` only (so never
    through unknown space), from the robot's cell, with 8-connected steps.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    cfg = cfg or YieldConfig()
    cost = np.asarray(costmap, dtype=np.uint8)
    rx, ry = float(robot_xy[0]), float(robot_xy[1])
    sr = cfg.search_radius
    win = spec.window((rx - sr, ry - sr, rx + sr, ry + sr))
    if win.empty:
        return None
    sub = cost[win.slices]
    h, w = sub.shape
    ok = sub < cfg.lethal_cost
    rc = spec.world_to_cell([[rx, ry]])[0]
    sx, sy = int(rc[0]) - win.ix0, int(rc[1]) - win.iy0
    if not (0 <= sx < w and 0 <= sy < h):
        return None
    # never through a mover's body (grown by the robot and the margin)
    iy0, ix0 = np.mgrid[0:h, 0:w]
    cxy = spec.cell_to_world(np.stack([ix0.ravel() + win.ix0, iy0.ravel() + win.iy0], axis=1))
    for m in movers:
        r = m.radius + robot_radius + cfg.margin
        ok &= (np.hypot(cxy[:, 0] - m.xy[0], cxy[:, 1] - m.xy[1]) >= r).reshape(h, w)
    ok[sy, sx] = True  # the robot's own cell, whatever the costmap says now
    idx = np.full((h, w), -1, dtype=np.int64)
    n = int(ok.sum())
    idx[ok] = np.arange(n)
    mult = 1.0 + cfg.cost_weight * np.minimum(sub.astype(np.float64), 252.0) / 252.0
    rows, cols, vals = [], [], []
    res = spec.resolution
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        y0, y1 = max(0, -dy), h - max(0, dy)
        x0, x1 = 0, w - dx
        a = ok[y0:y1, x0:x1] & ok[y0 + dy : y1 + dy, x0 + dx : x1 + dx]
        if dx and dy:  # no corner cutting
            a &= ok[y0 + dy : y1 + dy, x0:x1] & ok[y0:y1, x0 + dx : x1 + dx]
        ia = idx[y0:y1, x0:x1][a]
        ib = idx[y0 + dy : y1 + dy, x0 + dx : x1 + dx][a]
        step = res * math.hypot(dx, dy)
        wgt = step * 0.5 * (mult[y0:y1, x0:x1][a] + mult[y0 + dy : y1 + dy, x0 + dx : x1 + dx][a])
        rows += [ia, ib]
        cols += [ib, ia]
        vals += [wgt, wgt]
    if not rows:
        return None
    graph = coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()
    dist = dijkstra(graph, indices=int(idx[sy, sx]), limit=sr * (1.0 + cfg.cost_weight))
    iy, ix = np.nonzero(ok)
    xy = spec.cell_to_world(np.stack([ix + win.ix0, iy + win.iy0], axis=1))
    good = np.isfinite(dist)
    for m in movers:
        la, lb, hw = lane(m, robot_radius, cfg)
        good &= _segment_distance(xy, la, lb) >= hw + cfg.step_out
        good &= np.hypot(xy[:, 0] - m.xy[0], xy[:, 1] - m.xy[1]) >= hw + cfg.step_out
    if not good.any():
        return None
    # prefer open cells: the cost of standing there counts like travelling 1 m through it
    score = np.where(good, dist + (mult[iy, ix] - 1.0), np.inf)
    k = int(np.argmin(score))
    travel = math.hypot(xy[k, 0] - rx, xy[k, 1] - ry)
    return (float(xy[k, 0]), float(xy[k, 1])), float(max(dist[k], travel))
