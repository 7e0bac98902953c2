"""Online SLAM on live scans: the Mapper fed one scan at a time, the robot map re-rendered at a
fixed period, the ``map -> odom`` correction, and latency figures.

:class:`RobotMapRenderer` keeps the robot map as a log-odds layer and, between loop closures,
only inserts the beams of nodes added since the last render. When the pose graph moves a node
already drawn by more than ``move_tolerance`` cells at the end of its longest beam (a loop
closure, or an optimisation that bends the trajectory), the whole map is drawn again from the
current node poses, which is what ``Mapper.occupancy`` gives offline. The grid grows in steps of
``grow_margin`` metres, on the same cell lattice, so the session re-homes its layers rarely and
by whole cells.

:class:`LiveSlam` is the SLAM thread: it pops released scans from a :class:`ScanIngest`, adds them
to the Mapper in stamp order, and every ``map_period`` seconds (while scans arrive) renders the map
and hands it, with the robot pose and the ``map -> odom`` transform, to its sink. Every scan is
processed; a backlog only delays it (``stats()['backlog_max']`` says by how much).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np
import numpy.typing as npt

from augmap.geometry import Pose2, wrap_angle
from augmap.grid.occupancy import LogOddsParams, logit
from augmap.grid.spec import GridSpec
from augmap.link.ingest import Released, ScanIngest
from augmap.slam.config import SlamConfig
from augmap.slam.mapper import Mapper
from augmap.slam.submaps import Submap
from augmap.typing import FloatArray, I8Array


@nb.njit(cache=True, nogil=True)
def _warp_add(
    acc: FloatArray,
    cnt: npt.NDArray[np.int32],
    grid: npt.NDArray[np.float32],
    gx0: float,
    gy0: float,
    gres: float,
    c: float,
    s: float,
    tx: float,
    ty: float,
    ox: float,
    oy: float,
    ores: float,
    ix0: int,
    iy0: int,
    ix1: int,
    iy1: int,
    sign: int,
    pos_scale: float,
    neg_scale: float,
) -> None:
    """Add (sign +1) or remove (-1) a submap's evidence, sampled at each output cell centre.

    A submap cell's log-odds is re-weighted to the map's sensor model: ``pos_scale`` (hits) and
    ``neg_scale`` (misses) are the ratios of the map's per-observation log-odds to the submap's.
    """
    gh, gw = grid.shape
    for iy in range(iy0, iy1):
        wy = oy + (iy + 0.5) * ores - ty
        for ix in range(ix0, ix1):
            wx = ox + (ix + 0.5) * ores - tx
            lx = c * wx + s * wy
            ly = -s * wx + c * wy
            u = int(math.floor((lx - gx0) / gres))
            v = int(math.floor((ly - gy0) / gres))
            if u < 0 or v < 0 or u >= gw or v >= gh:
                continue
            p = grid[v, u]
            if p <= 0.0:
                continue
            lo = math.log(p / (1.0 - p))
            acc[iy, ix] += sign * lo * (pos_scale if lo > 0.0 else neg_scale)
            cnt[iy, ix] += sign


@dataclass
class _Drawn:
    pose: Pose2
    grid: npt.NDArray[np.float32]
    origin: tuple[float, float]
    window: tuple[int, int, int, int]
    scans: int
    radius: float


class RobotMapRenderer:
    """The robot map as the composite of the Mapper's submaps at their optimised poses.

    As Cartographer assembles its map: each submap's probability grid is resampled at its
    current global pose and the log-odds of all submaps are summed per cell (-1 where no
    submap observed the cell). Submap grids use a weak per-scan model (``p_hit`` 0.55,
    ``p_miss`` 0.49, good for matching); each cell's log-odds is turned into the equivalent
    number of observations and re-weighted with the map model (``map_p_hit``/``map_p_miss``,
    the offline map's), then clamped like the offline map, so a wall or a free cell seen a few
    times reads as occupied or free, as in ``augmap slam``'s map. A submap is drawn again
    only when its pose moved by more than ``move_tolerance`` cells at its far corner (an
    optimisation or loop closure) or, while it is active, when it received scans: its old
    contribution is subtracted exactly (float64 sums, integer observation counts) and the new
    one added. The grid grows in steps of
    ``grow_margin`` metres on a fixed cell lattice, so the session re-homes its layers rarely
    and by whole cells.
    """

    def __init__(
        self,
        config: SlamConfig,
        resolution: float | None = None,
        grow_margin: float = 5.0,
        move_tolerance: float = 0.5,
        frame_id: str = "map",
    ) -> None:
        self.config = config
        self.resolution = float(resolution if resolution is not None else config.resolution)
        self.grow_margin = float(grow_margin)
        self.move_tolerance = float(move_tolerance)
        self.frame_id = frame_id
        self.spec: GridSpec | None = None
        self.acc = np.zeros((0, 0))
        self.cnt = np.zeros((0, 0), dtype=np.int32)
        self._drawn: dict[int, _Drawn] = {}
        c = config
        self._pos = float(logit(c.map_p_hit) / logit(c.p_hit))
        self._neg = float(logit(c.map_p_miss) / logit(c.p_miss))
        mp = LogOddsParams(p_hit=c.map_p_hit, p_miss=c.map_p_miss)
        self._lmin, self._lmax = mp.l_min, mp.l_max
        self.redrawn = 0  # submap draws after the first (moved or grown submaps)
        self.full_renders = 0  # renders that redrew every submap
        self.incremental_renders = 0

    def _corners(self, sm: Submap, pose: Pose2) -> FloatArray:
        x0, y0, x1, y1 = sm.bbox()
        return pose.apply(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]))

    def _fit(self, pts: FloatArray) -> bool:
        """Make the spec contain ``pts`` (margin, same lattice); True if it changed."""
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        m, res = self.grow_margin, self.resolution
        if self.spec is None:
            x0 = math.floor((lo[0] - m) / res) * res
            y0 = math.floor((lo[1] - m) / res) * res
            w = math.ceil((hi[0] + m - x0) / res)
            h = math.ceil((hi[1] + m - y0) / res)
            self.spec = GridSpec(res, w, h, (x0, y0, 0.0), self.frame_id)
            self.acc = np.zeros(self.spec.shape)
            self.cnt = np.zeros(self.spec.shape, dtype=np.int32)
            return True
        g = self.spec.world_to_grid(np.array([lo, hi]))
        if g.min() >= 0 and g[1, 0] < self.spec.width and g[1, 1] < self.spec.height:
            return False
        new, (dx, dy) = self.spec.grow((lo[0] - m, lo[1] - m, hi[0] + m, hi[1] + m))
        acc = np.zeros(new.shape)
        cnt = np.zeros(new.shape, dtype=np.int32)
        h, w = self.acc.shape
        acc[dy : dy + h, dx : dx + w] = self.acc
        cnt[dy : dy + h, dx : dx + w] = self.cnt
        for d in self._drawn.values():
            a, b, c, e = d.window
            d.window = (a + dx, b + dy, c + dx, e + dy)
        self.spec, self.acc, self.cnt = new, acc, cnt
        return True

    def _window(self, corners: FloatArray) -> tuple[int, int, int, int]:
        assert self.spec is not None
        g = self.spec.world_to_grid(corners)
        ix0 = max(0, math.floor(g[:, 0].min()))
        iy0 = max(0, math.floor(g[:, 1].min()))
        ix1 = min(self.spec.width, math.ceil(g[:, 0].max()) + 1)
        iy1 = min(self.spec.height, math.ceil(g[:, 1].max()) + 1)
        return ix0, iy0, ix1, iy1

    def _apply(self, d: _Drawn, sign: int) -> None:
        assert self.spec is not None
        p = d.pose
        ox, oy, _ = self.spec.origin
        ix0, iy0, ix1, iy1 = d.window
        _warp_add(
            self.acc,
            self.cnt,
            d.grid,
            d.origin[0],
            d.origin[1],
            self.resolution,
            math.cos(p.yaw),
            math.sin(p.yaw),
            p.x,
            p.y,
            ox,
            oy,
            self.resolution,
            ix0,
            iy0,
            ix1,
            iy1,
            sign,
            self._pos,
            self._neg,
        )

    def render(self, mapper: Mapper) -> tuple[GridSpec, I8Array, bool] | None:
        """(spec, int8 map, whether every submap was redrawn), or None before the first scan."""
        subs = [sm for sm in mapper.submaps if sm.index in mapper.graph.submaps]
        if not subs:
            return None
        poses = {sm.index: mapper.graph.submaps[sm.index] for sm in subs}
        corners = np.concatenate([self._corners(sm, poses[sm.index]) for sm in subs])
        self._fit(corners)
        tol = self.move_tolerance * self.resolution
        todo = []
        for sm in subs:
            pose = poses[sm.index]
            d = self._drawn.get(sm.index)
            if d is not None:
                moved = (
                    math.hypot(pose.x - d.pose.x, pose.y - d.pose.y)
                    + abs(wrap_angle(pose.yaw - d.pose.yaw)) * d.radius
                )
                changed = sm.num_scans != d.scans or (sm.grid is not d.grid and not sm.finished)
                if moved <= tol and not changed and not (sm.finished and d.grid is not sm.grid):
                    continue
            todo.append(sm)
        for sm in todo:
            pose = poses[sm.index]
            old = self._drawn.pop(sm.index, None)
            if old is not None:
                self._apply(old, -1)
                self.redrawn += 1
            c = self._corners(sm, pose)
            radius = float(np.hypot(c[:, 0] - pose.x, c[:, 1] - pose.y).max())
            grid = sm.grid if sm.finished else sm.grid.copy()
            d = _Drawn(pose, grid, sm.origin, self._window(c), sm.num_scans, radius)
            self._apply(d, +1)
            self._drawn[sm.index] = d
        full = len(todo) == len(subs)
        if full:
            self.full_renders += 1
        else:
            self.incremental_renders += 1
        assert self.spec is not None
        p = 1.0 / (1.0 + np.exp(-np.clip(self.acc, self._lmin, self._lmax)))
        out = np.rint(p * 100.0).astype(np.int8)
        out[self.cnt <= 0] = -1
        return self.spec, out, full


@dataclass
class MapUpdate:
    """What the SLAM thread hands to its sink at each render."""

    spec: GridSpec
    data: I8Array
    stamp: float  # message time of the newest scan in it
    robot_pose: Pose2  # robot in the map frame
    map_to_odom: Pose2 | None  # odom frame in the map frame (None without odometry)
    full: bool
    scans: int
    loop_closures: int


@dataclass
class LatencyLog:
    """Seconds from a scan's arrival to the publication of the first map that includes it."""

    values: list[float] = field(default_factory=list)

    def add(self, arrived: list[float], published: float) -> None:
        self.values.extend(published - a for a in arrived)

    def summary(self) -> dict[str, float | int | None]:
        if not self.values:
            return {"n": 0, "p50": None, "p99": None, "max": None}
        v = np.asarray(self.values)
        return {
            "n": len(v),
            "p50": round(float(np.percentile(v, 50)), 4),
            "p99": round(float(np.percentile(v, 99)), 4),
            "max": round(float(v.max()), 4),
        }


Sink = Callable[[MapUpdate], None]


class LiveSlam:
    """The SLAM thread (see the module doc). ``start()``, ``stop()``, ``stats()``.

    Args:
        ingest: where released scans come from.
        sink: called on the SLAM thread with each rendered :class:`MapUpdate`; its return marks
            the moment the map counts as published (latency figures).
        config: SLAM configuration.
        map_period: seconds between renders while scans arrive (the robot layer's rate).
        resolution: robot map cell size (default the config's).
    """

    def __init__(
        self,
        ingest: ScanIngest,
        sink: Sink,
        config: SlamConfig | None = None,
        map_period: float = 1.0,
        resolution: float | None = None,
        frame_id: str = "map",
    ) -> None:
        self.ingest = ingest
        self.sink = sink
        self.config = config or SlamConfig()
        self.mapper = Mapper(self.config)
        self.renderer = RobotMapRenderer(self.config, resolution, frame_id=frame_id)
        self.map_period = float(map_period)
        self.latency = LatencyLog()
        self.lock = threading.Lock()  # held while the mapper changes (readers: anchors, stats)
        self._unrendered: list[float] = []
        self._last_render = 0.0
        self._last_stamp = 0.0
        self._last_pose = Pose2()
        self._last_odom: Pose2 | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._idle = threading.Event()
        self.processed = 0
        self.without_odometry = 0
        self.renders = 0
        self.backlog_max = 0
        self.busy_s = 0.0
        self.errors: list[str] = []
        self.on_render: list[Callable[[LiveSlam], None]] = []

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="augmap-slam", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Block until every released scan is processed and rendered (tests, replay end)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.ingest.poll()
            if self._idle.wait(0.05) and self.ingest.ready == 0 and not self._unrendered:
                return True
        return False

    def _run(self) -> None:
        while not self._stop.is_set():
            r = self.ingest.pop(timeout=0.1)
            if r is None:
                if self._unrendered:
                    self._render()
                self._idle.set()
                continue
            self._idle.clear()
            self.backlog_max = max(self.backlog_max, self.ingest.ready)
            t0 = time.perf_counter()
            try:
                self._add(r)
            except Exception as e:  # a scan SLAM cannot use must not stop the session
                self.errors.append(f"scan {r.record.timestamp_text}: {e}")
                del self.errors[:-20]
            self.busy_s += time.perf_counter() - t0
            if time.monotonic() - self._last_render >= self.map_period:
                self._render()

    def _add(self, r: Released) -> None:
        with self.lock:
            pose = self.mapper.add_scan(r.record)
        self.processed += 1
        if not r.odom_ok:
            self.without_odometry += 1
        self._unrendered.append(r.arrived)
        self._last_stamp = r.record.timestamp
        self._last_pose = pose
        if r.record.odom is not None:
            self._last_odom = r.record.odom

    def _render(self) -> None:
        t0 = time.perf_counter()
        self._last_render = time.monotonic()
        with self.lock:
            out = self.renderer.render(self.mapper)
            # the newest scan's pose after any optimisation the render saw
            pose = self._latest_pose()
            closures = self.mapper.loop_closures
            nscans = len(self.mapper.scans)
        if out is None:
            self._unrendered.clear()
            return
        spec, data, full = out
        m2o = pose @ self._last_odom.inverse() if self._last_odom is not None else None
        upd = MapUpdate(spec, data, self._last_stamp, pose, m2o, full, nscans, closures)
        try:
            self.sink(upd)
        except Exception as e:
            self.errors.append(f"map sink: {e}")
            del self.errors[:-20]
        self.latency.add(self._unrendered, time.monotonic())
        self._unrendered = []
        self.renders += 1
        for cb in list(self.on_render):
            try:
                cb(self)
            except Exception as e:
                self.errors.append(f"render hook: {e}")
                del self.errors[:-20]
        self.busy_s += time.perf_counter() - t0

    def _latest_pose(self) -> Pose2:
        """The newest scan's robot pose under the current graph estimate (call with the lock)."""
        m = self.mapper
        if not m.scans or not m.nodes:
            return self._last_pose
        n = m.nodes[-1]
        g = m.node_poses()[-1]
        return g @ n.local.inverse() @ m.scans[-1].local

    def trajectory(self) -> list[tuple[str, Pose2]]:
        with self.lock:
            return self.mapper.trajectory()

    def stats(self) -> dict[str, Any]:
        return {
            "processed": self.processed,
            "without_odometry": self.without_odometry,
            "renders": self.renders,
            "full_renders": self.renderer.full_renders,
            "incremental_renders": self.renderer.incremental_renders,
            "loop_closures": self.mapper.loop_closures,
            "nodes": len(self.mapper.nodes),
            "backlog_max": self.backlog_max,
            "busy_s": round(self.busy_s, 3),
            "latency_s": self.latency.summary(),
            "errors": self.errors[-5:],
        }
