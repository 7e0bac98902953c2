"""Predicted people -> dynamic layer -> slow / pause / replan decisions, with replanning latency.

The patrol-robot paper's behaviour: a person's position predicted about 1 s ahead (by
:mod:`augmap.nav.tracking`) is grown by an uncertainty radius and marked non-traversable; when
that region meets the current A* path the robot slows down, pauses until the corridor is clear,
and then A* replans (the paper reports 0.42 s per replan on average). Every replan here is timed
(costmap fetch, composition, search and smoothing) and kept in :attr:`Replanner.events`.

Pieces:

- :class:`PredictedObstacle`: sampled predicted positions (K, 2) of one person with a radius each
  (person radius + ``n_sigma`` x the largest standard deviation of the predicted covariance);
  :func:`obstacles_from_tracker` builds them from a :class:`~augmap.nav.tracking.PeopleTracker`.
- :class:`DynamicLayer`: per-cell expiry times on a :class:`~augmap.grid.spec.GridSpec`; the
  swept discs of the predictions are blocked until ``now + ttl``; :meth:`DynamicLayer.apply`
  writes them as lethal into a copy of a nav2 costmap, :meth:`DynamicLayer.to_int8` exports an
  OccupancyGrid-valued layer for the session's merge.
- :class:`Replanner`: the per-tick state machine the simulator's patrol loop calls;
  :func:`replan_picture` draws one tick (costmap, blocked cells, predictions, path) as PNG.

Driving it from a control loop (the simulator does this every tick)::

    replanner = Replanner(spec, lambda: session_costmap(), ReplanConfig())
    replanner.set_goal(robot_xy, goal_xy, now)            # first plan (timed)
    while True:
        tracker.update(now, people_xy)                      # map-frame detections
        obstacles = obstacles_from_tracker(tracker, now, replanner.config)
        d = replanner.step(now, robot_xy, obstacles)
        # d.action: "continue" | "slow" | "pause" | "replan" | "arrived" | "blocked" | "idle"
        # d.speed_scale in [0, 1] scales the commanded speed; follow d.path (a smoothed Path)
        # d.latency_s is set when this tick replanned

Decisions, in order: arrived within ``goal_tolerance``; replan when the static costmap now
blocks the remaining path or the robot strayed more than ``max_deviation`` from it; otherwise
find the first blocked cell on the path ahead (within ``lookahead``): nearer than
``pause_distance`` -> pause (after ``max_pause_s`` of pausing, replan around the person if a way
exists); nearer than ``slow_distance`` -> slow to ``slow_factor``; clear -> continue, and after a
pause, once the corridor has stayed clear for ``clear_time_s``, replan from where the robot
stands (the paper's order). ``policy="replan"`` replans around a conflict at once instead.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError, StateError
from augmap.grid.spec import GridSpec, Window
from augmap.merge.costvalues import LETHAL_OBSTACLE
from augmap.nav.astar import AStarConfig, AStarPlanner, NoPathError, Path, smooth_path
from augmap.typing import FloatArray, U8Array

if TYPE_CHECKING:
    from augmap.grid.render import MapPicture
    from augmap.nav.tracking import PeopleTracker


Action = Literal["continue", "slow", "pause", "replan", "arrived", "blocked", "idle"]
Policy = Literal["pause_then_replan", "replan"]


@dataclass(frozen=True)
class PredictedObstacle:
    """A person's predicted positions (K, 2) (map frame, m) at ``times`` (K,) s ahead of now,
    each with a blocking ellipse ``shapes`` (K, 2, 2): a point p is blocked when
    ``(p - m)^T shapes^-1 (p - m) <= 1`` (a disc of radius r is ``r^2 I``).

    Build them with :meth:`discs` or :meth:`from_gaussian` (what the tracker gives).
    """

    id: int
    points: FloatArray
    shapes: FloatArray
    times: FloatArray

    def __post_init__(self) -> None:
        p = np.asarray(self.points, dtype=np.float64).reshape(-1, 2)
        e = np.asarray(self.shapes, dtype=np.float64).reshape(-1, 2, 2)
        t = np.asarray(self.times, dtype=np.float64).reshape(-1)
        if not (p.shape[0] == e.shape[0] == t.shape[0]) or p.shape[0] == 0:
            raise InputError(
                f"obstacle {self.id}: points {p.shape}, shapes {e.shape} and times "
                f"{t.shape} must have the same, non-zero length"
            )
        if not (np.isfinite(p).all() and np.isfinite(e).all()):
            raise InputError(f"obstacle {self.id}: points and shapes must be finite")
        lam = np.linalg.eigvalsh(0.5 * (e + np.swapaxes(e, 1, 2)))
        if (lam <= 0).any():
            raise InputError(
                f"obstacle {self.id}: shapes must be positive definite "
                f"(radii > 0), smallest eigenvalue {lam.min():.3g}"
            )
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "shapes", e)
        object.__setattr__(self, "times", t)

    @staticmethod
    def discs(
        id: int, points: npt.ArrayLike, radii: npt.ArrayLike, times: npt.ArrayLike | None = None
    ) -> PredictedObstacle:
        """Round blocking regions of the given radii (m)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (p.shape[0],))
        t = np.zeros(p.shape[0]) if times is None else np.asarray(times, dtype=np.float64)
        return PredictedObstacle(id, p, r[:, None, None] ** 2 * np.eye(2), t)

    @staticmethod
    def from_gaussian(
        id: int,
        means: npt.ArrayLike,
        covs: npt.ArrayLike,
        times: npt.ArrayLike,
        person_radius: float,
        n_sigma: float,
        max_growth: float = math.inf,
    ) -> PredictedObstacle:
        """The ``n_sigma`` ellipse of each predicted covariance, each semi-axis grown by the
        person's radius (and its uncertainty part capped at ``max_growth`` m)."""
        c = np.asarray(covs, dtype=np.float64).reshape(-1, 2, 2)
        lam, vec = np.linalg.eigh(0.5 * (c + np.swapaxes(c, 1, 2)))
        semi = np.minimum(n_sigma * np.sqrt(np.maximum(lam, 0.0)), max_growth) + person_radius
        semi = np.maximum(semi, 1e-6)
        shapes = np.einsum("kij,kj,klj->kil", vec, semi**2, vec)
        return PredictedObstacle(
            id, np.asarray(means, dtype=np.float64), shapes, np.asarray(times, dtype=np.float64)
        )

    @property
    def radii(self) -> FloatArray:
        """(K,) largest semi-axis of each blocking ellipse (m)."""
        return np.sqrt(np.linalg.eigvalsh(self.shapes)[:, -1])


def uncertainty_radius(cov: npt.ArrayLike, person_radius: float, n_sigma: float) -> FloatArray:
    """person_radius + n_sigma * sqrt(largest eigenvalue) of (K, 2, 2) position covariances."""
    c = np.asarray(cov, dtype=np.float64).reshape(-1, 2, 2)
    lam = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2)))[:, -1]
    return person_radius + n_sigma * np.sqrt(np.maximum(lam, 0.0))


@dataclass(frozen=True, slots=True)
class ReplanConfig:
    """Distances in metres along the path, times in seconds.

    Attributes:
        horizon_s, steps: how far ahead people are predicted and in how many samples.
        person_radius: a person's body radius (m), grown by ``n_sigma`` standard deviations
            of the predicted position (along each axis of its covariance ellipse, at most by
            ``max_growth`` m).
        ttl_s: time-to-live of blocked dynamic cells (they are refreshed every tick).
        lookahead: only path conflicts nearer than this count (m).
        slow_distance, pause_distance: conflict distance that slows / pauses the robot (m).
        slow_factor: speed scale while slowing.
        max_pause_s: pause this long at most, then replan around the person.
        clear_time_s: the corridor must stay clear this long before a paused robot replans.
        max_deviation: replan when the robot is farther than this from its path (m).
        goal_tolerance: arrived within this distance of the goal (m).
        policy: "pause_then_replan" (the paper) or "replan" (go around at once).
        smooth: line-of-sight smoothing of every plan.
    """

    horizon_s: float = 1.0
    steps: int = 5
    person_radius: float = 0.3
    n_sigma: float = 2.0
    max_growth: float = 0.5
    ttl_s: float = 0.3
    lookahead: float = 3.0
    slow_distance: float = 2.0
    pause_distance: float = 1.0
    slow_factor: float = 0.5
    max_pause_s: float = 5.0
    clear_time_s: float = 0.5
    max_deviation: float = 0.5
    goal_tolerance: float = 0.15
    policy: Policy = "pause_then_replan"
    smooth: bool = True

    def __post_init__(self) -> None:
        for name in (
            "horizon_s",
            "person_radius",
            "n_sigma",
            "max_growth",
            "ttl_s",
            "lookahead",
            "slow_distance",
            "pause_distance",
            "max_pause_s",
            "clear_time_s",
            "max_deviation",
            "goal_tolerance",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"ReplanConfig.{name} must be a finite number >= 0, got {v!r}")
        if not 0.0 <= self.slow_factor <= 1.0:
            raise InputError(
                f"ReplanConfig.slow_factor must be in [0, 1], got {self.slow_factor!r}"
            )
        if self.pause_distance > self.slow_distance:
            raise InputError(
                f"ReplanConfig.pause_distance ({self.pause_distance}) must not exceed "
                f"slow_distance ({self.slow_distance})"
            )
        if self.steps < 0:
            raise InputError(f"ReplanConfig.steps must be >= 0, got {self.steps!r}")
        if self.policy not in ("pause_then_replan", "replan"):
            raise InputError(
                f"ReplanConfig.policy must be 'pause_then_replan' or 'replan', got {self.policy!r}"
            )


def obstacles_from_tracker(
    tracker: PeopleTracker,
    now: float,
    config: ReplanConfig | None = None,
    radii: dict[int, float] | None = None,
) -> list[PredictedObstacle]:
    """Predicted obstacles of the tracker's confirmed people, from ``now`` to the horizon.

    ``radii`` gives a track's own blocking radius (its body's measured size plus the
    robot's), for the tracks it names; the others use ``config.person_radius``.
    """
    cfg = config if config is not None else ReplanConfig()
    out = []
    times = np.linspace(0.0, cfg.horizon_s, cfg.steps + 1)
    for tid, means, covs in tracker.predictions(cfg.horizon_s, cfg.steps, t=now):
        r = cfg.person_radius if radii is None else radii.get(tid, cfg.person_radius)
        out.append(
            PredictedObstacle.from_gaussian(tid, means, covs, times, r, cfg.n_sigma, cfg.max_growth)
        )
    return out


class DynamicLayer:
    """Cells blocked by predicted people until an expiry time (s, the caller's clock)."""

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        self.expiry = np.full(spec.shape, -np.inf, dtype=np.float64)

    def clear(self) -> None:
        """Unblock every cell."""
        self.expiry.fill(-np.inf)

    def grow_to(self, spec: GridSpec, offset: tuple[int, int]) -> None:
        """Follow the session when its grid grows (old cell (ix, iy) -> (ix + dx, iy + dy))."""
        new = np.full(spec.shape, -np.inf, dtype=np.float64)
        dx, dy = offset
        h, w = self.expiry.shape
        new[dy : dy + h, dx : dx + w] = self.expiry
        self.expiry = new
        self.spec = spec

    def mark(self, obstacles: Iterable[PredictedObstacle], now: float, ttl: float) -> Window:
        """Block the swept ellipses of each obstacle's predicted track until ``now + ttl``.

        Between consecutive predicted samples the centre and the ellipse are interpolated, at
        most half the smallest semi-axis apart, so a fast walker leaves no gaps. Returns the
        touched window.
        """
        until = now + ttl
        touched = Window(0, 0, 0, 0)
        for ob in obstacles:
            pts, shp = ob.points, ob.shapes
            minor = np.sqrt(np.linalg.eigvalsh(shp)[:, 0])
            samples_p = [pts[:1]]
            samples_e = [shp[:1]]
            for k in range(len(pts) - 1):
                gap = float(np.hypot(*(pts[k + 1] - pts[k])))
                n = max(1, math.ceil(gap / (0.5 * min(minor[k], minor[k + 1]))))
                f = np.arange(1, n + 1, dtype=np.float64) / n
                samples_p.append(pts[k] + f[:, None] * (pts[k + 1] - pts[k]))
                samples_e.append(shp[k] + f[:, None, None] * (shp[k + 1] - shp[k]))
            touched = touched.union(
                self._ellipses(np.concatenate(samples_p), np.concatenate(samples_e), until)
            )
        return touched

    def _ellipses(self, ms: FloatArray, es: FloatArray, until: float) -> Window:
        """Block the union of ellipses (S, 2) centres, (S, 2, 2) shapes: one window, one
        vectorised test of every cell against every ellipse."""
        r = np.sqrt(np.linalg.eigvalsh(es)[:, -1])
        pad = r + self.spec.resolution
        lo = (ms - pad[:, None]).min(axis=0)
        hi = (ms + pad[:, None]).max(axis=0)
        win = self.spec.window((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
        if win.empty:
            return win
        iy, ix = np.mgrid[win.iy0 : win.iy1, win.ix0 : win.ix1]
        xy = self.spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
        inv = np.linalg.inv(es)
        inside = np.zeros(len(xy), dtype=bool)
        for k in range(len(ms)):  # a handful of samples; each a vectorised test of the cells
            near = np.abs(xy - ms[k]).max(axis=1) <= pad[k]
            d = xy[near] - ms[k]
            q = np.einsum("ni,ij,nj->n", d, inv[k], d)
            sub = inside[near]
            sub |= q <= 1.0
            inside[near] = sub
        m = inside.reshape(iy.shape)
        view = self.expiry[win.slices]
        view[m] = np.maximum(view[m], until)
        return win

    def _ellipse(self, m: FloatArray, e: FloatArray, until: float) -> Window:
        r = float(np.sqrt(np.linalg.eigvalsh(e)[-1]))
        pad = r + self.spec.resolution
        win = self.spec.window((m[0] - pad, m[1] - pad, m[0] + pad, m[1] + pad))
        if win.empty:
            return win
        iy, ix = np.mgrid[win.iy0 : win.iy1, win.ix0 : win.ix1]
        d = self.spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1)) - m
        q = np.einsum("ni,ij,nj->n", d, np.linalg.inv(e), d)
        inside = (q <= 1.0).reshape(iy.shape)
        view = self.expiry[win.slices]
        view[inside] = np.maximum(view[inside], until)
        return win

    def blocked(self, now: float) -> npt.NDArray[np.bool_]:
        """Boolean ``[iy, ix]`` mask of the cells blocked at ``now``."""
        return self.expiry > now

    def apply(self, costmap: npt.ArrayLike, now: float, cost: int = LETHAL_OBSTACLE) -> U8Array:
        """A copy of a nav2 costmap with the blocked cells raised to ``cost`` (lethal)."""
        out = np.array(costmap, dtype=np.uint8, copy=True)
        m = self.blocked(now)
        out[m] = np.maximum(out[m], np.uint8(cost))
        return out

    def to_int8(self, now: float, unblocked: int = -1) -> npt.NDArray[np.int8]:
        """OccupancyGrid values: 100 where blocked, ``unblocked`` (-1: no information) elsewhere."""
        out = np.full(self.spec.shape, unblocked, dtype=np.int8)
        out[self.blocked(now)] = 100
        return out


@dataclass(frozen=True)
class ReplanEvent:
    """One (re)planning attempt: when, why, how long it took (s) and what came of it."""

    t: float
    reason: str
    latency_s: float
    success: bool
    expanded: int
    length_m: float | None


@dataclass(frozen=True)
class Decision:
    """What the robot should do this tick.

    Attributes:
        action: continue / slow / pause / replan / arrived / blocked (no path at all) / idle.
        speed_scale: multiply the commanded speed by this (0 = stop).
        path: the path to follow (after a replan: the new one).
        reason: a sentence for logs and the UI.
        conflict_distance: metres along the path to the first predicted-blocked cell, if any.
        latency_s: the replan's latency when this tick replanned.
    """

    t: float
    action: Action
    speed_scale: float
    path: Path | None
    reason: str
    conflict_distance: float | None = None
    latency_s: float | None = None


@dataclass
class _Track:
    dense: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    points: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    s: FloatArray = field(default_factory=lambda: np.zeros(0))
    progress: int = 0


class Replanner:
    """The per-tick replanning state machine (see the module docstring).

    Args:
        spec: the grid of the costmaps the provider returns.
        costmap_provider: returns the current static (merged, inflated) nav2 costmap, uint8
            ``[iy, ix]`` on ``spec``; called on every tick and every replan.
        config: decision distances and times.
        planner_config: the A* graph (connectivity, cost weight, unknown handling).
    """

    def __init__(
        self,
        spec: GridSpec,
        costmap_provider: Callable[[], npt.ArrayLike],
        config: ReplanConfig | None = None,
        planner_config: AStarConfig | None = None,
    ) -> None:
        self.spec = spec
        self.costmap_provider = costmap_provider
        self.config = config if config is not None else ReplanConfig()
        self.planner = AStarPlanner(planner_config)
        self.planner.warmup()
        self.dynamic = DynamicLayer(spec)
        self.events: list[ReplanEvent] = []
        self.goal: FloatArray | None = None
        self.path: Path | None = None
        self.state: Literal["idle", "follow", "slow", "pause", "arrived", "blocked"] = "idle"
        self._track = _Track()
        self._pause_since: float | None = None
        self._clear_since: float | None = None

    # -- planning -------------------------------------------------------------------------------
    def _static(self) -> U8Array:
        cost = np.asarray(self.costmap_provider())
        if cost.shape != self.spec.shape or cost.dtype != np.uint8:
            raise InputError(
                f"costmap_provider returned {cost.dtype} {cost.shape}, expected "
                f"uint8 {self.spec.shape}"
            )
        return cost

    @property
    def latencies(self) -> list[float]:
        """Latency (s) of every planning attempt, in order."""
        return [e.latency_s for e in self.events]

    def set_goal(
        self, start: Sequence[float] | FloatArray, goal: Sequence[float] | FloatArray, now: float
    ) -> Path:
        """Plan a new route (timed like every replan). Raises NoPathError if there is none."""
        self.goal = np.asarray(goal, dtype=np.float64).reshape(2)
        self.state = "follow"
        self._pause_since = None
        self._clear_since = None
        path = self._plan(
            np.asarray(start, dtype=np.float64).reshape(2), now, "new goal", with_dynamic=True
        )
        if path is None:
            self.state = "blocked"
            err = self.events[-1].reason
            raise NoPathError("unreachable", err)
        return path

    def _plan(self, start: FloatArray, now: float, reason: str, with_dynamic: bool) -> Path | None:
        if self.goal is None:
            raise StateError("no goal set: call set_goal() first")
        t0 = time.perf_counter()
        base = self._static()
        cost = base
        if with_dynamic:
            cost = self.dynamic.apply(base, now)
            # the robot may stand inside a predicted disc: never block its own cells
            sc = self.spec.world_to_cell(start[None])[0]
            if self.spec.contains(sc)[0]:
                y0, x0 = max(0, sc[1] - 1), max(0, sc[0] - 1)
                cost[y0 : sc[1] + 2, x0 : sc[0] + 2] = base[y0 : sc[1] + 2, x0 : sc[0] + 2]
        try:
            path = self.planner.plan(cost, self.spec, start, self.goal)
            if self.config.smooth:
                path = smooth_path(path, cost, self.spec)
        except NoPathError as e:
            dt = time.perf_counter() - t0
            self.events.append(ReplanEvent(now, f"{reason}: {e}", dt, False, e.expanded, None))
            return None
        dt = time.perf_counter() - t0
        self.events.append(ReplanEvent(now, reason, dt, True, path.expanded, path.length_m))
        self._set_path(path)
        return path

    def _set_path(self, path: Path) -> None:
        self.path = path
        dense = path.dense_cells()
        pts = self.spec.cell_to_world(dense)
        seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
        self._track = _Track(dense, pts, np.concatenate([[0.0], np.cumsum(seg)]), 0)

    # -- per tick ---------------------------------------------------------------------------------
    def step(
        self,
        now: float,
        robot: Sequence[float] | FloatArray,
        obstacles: Iterable[PredictedObstacle] = (),
    ) -> Decision:
        """One control tick at time ``now`` (s) with the robot at ``robot`` (x, y) in metres."""
        cfg = self.config
        xy = np.asarray(robot, dtype=np.float64).reshape(-1)[:2]
        self.dynamic.mark(obstacles, now, cfg.ttl_s)
        if self.goal is None:
            return Decision(now, "idle", 0.0, None, "no goal")
        if float(np.hypot(*(xy - self.goal))) <= cfg.goal_tolerance:
            self.state = "arrived"
            return Decision(now, "arrived", 0.0, self.path, "goal reached")
        if self.path is None or self.state == "blocked":
            return self._replan(now, xy, "retrying: there was no path", with_dynamic=True)
        tr = self._track
        # progress: nearest path cell at or after the last one
        d = np.hypot(*(tr.points[tr.progress :] - xy).T)
        tr.progress += int(np.argmin(d))
        deviation = float(d.min())
        static = self._static()
        ahead = tr.dense[tr.progress :]
        trav = self.planner.config.traversable(static[ahead[:, 1], ahead[:, 0]])
        if not trav.all():
            return self._replan(now, xy, "the map now blocks the path", with_dynamic=True)
        if deviation > cfg.max_deviation:
            return self._replan(now, xy, f"robot {deviation:.2f} m off the path", with_dynamic=True)
        blocked = self.dynamic.expiry[ahead[:, 1], ahead[:, 0]] > now  # path cells only
        conflict: float | None = None
        if blocked.any():
            k = int(np.argmax(blocked))
            dist = float(tr.s[tr.progress + k] - tr.s[tr.progress])
            if dist <= cfg.lookahead:
                conflict = dist
        return self._decide(now, xy, conflict)

    def _decide(self, now: float, xy: FloatArray, conflict: float | None) -> Decision:
        cfg = self.config
        if conflict is None or conflict > cfg.slow_distance:
            if self.state == "pause":
                if self._clear_since is None:
                    self._clear_since = now
                if now - self._clear_since >= cfg.clear_time_s:
                    return self._replan(now, xy, "the corridor is clear", with_dynamic=True)
                return Decision(
                    now, "pause", 0.0, self.path, "waiting for the corridor to stay clear", conflict
                )
            self.state = "follow"
            return Decision(now, "continue", 1.0, self.path, "path clear", conflict)
        self._clear_since = None
        if cfg.policy == "replan":
            d = self._replan(
                now, xy, f"person predicted on the path {conflict:.2f} m ahead", with_dynamic=True
            )
            if d.action == "replan":
                return d
            # no way around: fall back to slowing / pausing
        if conflict <= cfg.pause_distance:
            if self.state != "pause":
                self.state = "pause"
                self._pause_since = now
            assert self._pause_since is not None
            if now - self._pause_since >= cfg.max_pause_s and cfg.policy != "replan":
                d = self._replan(
                    now,
                    xy,
                    f"paused {now - self._pause_since:.1f} s: going around",
                    with_dynamic=True,
                )
                if d.action == "replan":
                    return d
                self.state = "pause"
                return Decision(
                    now, "pause", 0.0, self.path, "person on the path and no way around", conflict
                )
            return Decision(
                now,
                "pause",
                0.0,
                self.path,
                f"person predicted on the path {conflict:.2f} m ahead",
                conflict,
            )
        if self.state == "pause":  # still paused: wait until the conflict is gone
            return Decision(
                now,
                "pause",
                0.0,
                self.path,
                f"person still predicted {conflict:.2f} m ahead",
                conflict,
            )
        self.state = "slow"
        return Decision(
            now,
            "slow",
            cfg.slow_factor,
            self.path,
            f"person predicted on the path {conflict:.2f} m ahead",
            conflict,
        )

    def _replan(self, now: float, xy: FloatArray, reason: str, with_dynamic: bool) -> Decision:
        path = self._plan(xy, now, reason, with_dynamic)
        ev = self.events[-1]
        if path is None:
            if self.state in ("pause", "slow", "follow") and self.path is not None:
                # keep the old path; stand still until something changes
                return Decision(now, "pause", 0.0, self.path, ev.reason, latency_s=ev.latency_s)
            self.state = "blocked"
            return Decision(now, "blocked", 0.0, None, ev.reason, latency_s=ev.latency_s)
        self.state = "follow"
        self._pause_since = None
        self._clear_since = None
        return Decision(now, "replan", 1.0, path, reason, latency_s=ev.latency_s)

    def latency_stats(self) -> dict[str, float]:
        """Mean / median / max latency (s) and the count of planning attempts."""
        lat = np.asarray(self.latencies)
        if lat.size == 0:
            return {"count": 0.0, "mean_s": math.nan, "median_s": math.nan, "max_s": math.nan}
        return {
            "count": float(lat.size),
            "mean_s": float(lat.mean()),
            "median_s": float(np.median(lat)),
            "max_s": float(lat.max()),
        }


def replan_picture(
    replanner: Replanner,
    now: float,
    robot: Sequence[float] | FloatArray,
    obstacles: Iterable[PredictedObstacle] = (),
    decision: Decision | None = None,
) -> MapPicture:
    """A picture of one tick: the static costmap, the blocked dynamic cells (orange), each
    person's predicted track (magenta), the current path (blue), the robot and the goal.

    Save it with ``.save("tick.png")``; the title carries the decision when given.
    """
    from augmap.grid.render import MapPicture

    pic = MapPicture.of_costmap(replanner.spec, replanner._static())
    pic.tint(replanner.dynamic.blocked(now), (255, 140, 0), alpha=0.55, label="blocked by people")
    for ob in obstacles:
        pic.path(ob.points, colour=(200, 0, 200), width=2, label="predicted person track")
        pic.point(ob.points[0], colour=(200, 0, 200), radius=4)
    if replanner.path is not None:
        pic.path(replanner.path.points, colour=(0, 110, 255), width=2, label="path")
    xy = np.asarray(robot, dtype=np.float64).reshape(-1)
    pic.point(xy[:2], colour=(0, 170, 0), radius=5, label="robot")
    if replanner.goal is not None:
        pic.point(replanner.goal, colour=(220, 0, 0), radius=5, label="goal")
    if decision is not None:
        extra = f", replan {decision.latency_s * 1000:.1f} ms" if decision.latency_s else ""
        pic.title(f"t={now:.1f} s {decision.action} x{decision.speed_scale:.1f}{extra}")
    return pic
