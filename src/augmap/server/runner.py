"""The session's worker thread and the batching of its change events.

All session work runs on one thread (:meth:`SessionRunner.call`), so the event loop never blocks
on SQLite or rasterisation and the session sees one caller at a time. The session's change
events are read on that thread right after each update: the changed windows become one ``/ws``
``change`` frame per session version (:mod:`augmap.server.frames`), and snapshots of the
changed layers, objects and poses go to a :class:`Publisher` (the rosbridge topics,
:mod:`augmap.server.topics`), both handed to the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, ParamSpec, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from augmap.errors import AugmapError
from augmap.grid.spec import GridSpec, Window
from augmap.server import frames
from augmap.server.frames import LAYERS, Frame
from augmap.server.ws import DeltaHub
from augmap.session import ChangeEvent, Session

T = TypeVar("T")
P = ParamSpec("P")


@dataclass(frozen=True)
class Snapshot:
    """A layer as a change event left it, read on the session thread right after the change."""

    version: int
    layer: str
    window: Window
    spec: GridSpec
    full: npt.NDArray[Any]  # the whole layer
    part: npt.NDArray[Any] | None  # the changed window (None: a full refresh)
    stamp: float


@dataclass(frozen=True)
class PoseState:
    """A pose the session reported (map frame; ``z`` the head height for the headset)."""

    which: str  # "robot" or "hmd"
    x: float
    y: float
    yaw: float
    z: float
    frame_id: str
    stamp: float


class Publisher(Protocol):
    """Where the session's changes go besides ``/ws`` (called on the event loop)."""

    def layer(self, snap: Snapshot, delta: bool) -> None:
        """A layer changed: the whole layer, or the changed window when ``delta``."""
        ...

    def objects(self, version: int, geojson: str) -> None:
        """The objects changed (a GeoJSON FeatureCollection)."""
        ...

    def pose(self, version: int, pose: PoseState) -> None:
        """The robot's or the headset's pose changed."""
        ...


class SessionRunner:
    """Runs every session call on one thread and turns its change events into broadcasts.

    Args:
        session: the session (only ever touched on the worker thread).
        deltas: the ``/ws`` fan-out.
        publisher: the rosbridge topics (set later with :attr:`publisher` if need be).

    Attributes:
        robot_pose, hmd_pose: the latest pose frames (for ``/api/map`` and the planner).
        lag_max, lag_stalls: event-loop lag seen so far (``/healthz``).
    """

    def __init__(
        self, session: Session, deltas: DeltaHub, publisher: Publisher | None = None
    ) -> None:
        self.session = session
        self.deltas = deltas
        self.publisher = publisher
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="augmap-session")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._unsubscribe: Callable[[], None] | None = None
        self._thread_id: int | None = None
        self.spec: GridSpec = session.spec
        self.version: int = int(session.version)
        self.last_event = time.monotonic()
        self.robot_pose: Frame | None = None
        self.hmd_pose: Frame | None = None
        self._reset_version = -1
        self._batch: dict[int, Frame] = {}
        self._batch_lock = threading.Lock()
        self._in_call = False
        self._expirer: asyncio.Task[None] | None = None
        self._lagger: asyncio.Task[None] | None = None
        self.lag_max = 0.0
        self.lag_stalls = 0

    async def start(self, expire_every: float = 0.25) -> None:
        """Subscribe to the session, publish its state once and start the expiry and lag loops."""
        self._loop = asyncio.get_running_loop()
        await self.call(self._subscribe)
        await self.call(self._publish_all)
        self._expirer = self._loop.create_task(self._expire_loop(expire_every))
        self._lagger = self._loop.create_task(self._lag_loop())

    async def _lag_loop(self, tick: float = 0.05) -> None:
        """Event-loop lag: how late a 50 ms sleep wakes up (reported by /healthz)."""
        while True:
            t = time.perf_counter()
            await asyncio.sleep(tick)
            lag = time.perf_counter() - t - tick
            self.lag_max = max(self.lag_max, lag)
            if lag > 0.05:
                self.lag_stalls += 1

    async def _expire_loop(self, every: float) -> None:
        """Dynamic obstacles expire by time: let the session drop them even when idle."""
        while True:
            await asyncio.sleep(every)
            with contextlib.suppress(AugmapError):
                await self.call(self.session.expire)

    async def stop(self) -> None:
        """Stop the loops and unsubscribe from the session."""
        if self._lagger is not None:
            self._lagger.cancel()
        if self._expirer is not None:
            self._expirer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._expirer
        if self._unsubscribe is not None:
            with contextlib.suppress(Exception):
                await self.call(self._unsubscribe)
        await self.call(self.session.close)
        self._pool.shutdown(wait=True)

    async def call(self, fn: Callable[P, T], *args: P.args, **kwargs: P.kwargs) -> T:
        """Run ``fn(*args, **kwargs)`` on the session thread; its changes go out as one frame
        per session version once it returns."""

        def run() -> T:
            self._in_call = True
            try:
                return fn(*args, **kwargs)
            finally:
                self._in_call = False
                self._flush()

        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._pool, run)

    # -- on the session thread --
    def _subscribe(self) -> None:
        self._thread_id = threading.get_ident()
        self._unsubscribe = self.session.subscribe(self._on_event)

    def _publish_all(self) -> None:
        """Latch every map topic with the current state (startup and resets)."""
        s = self.session
        v = int(s.version)
        self.spec = s.spec
        full = s.spec.full_window()
        now = time.time()
        for name in LAYERS:
            self._post(Snapshot(v, name, full, s.spec, s.layer(name), None, now), delta=False)
        self._post_objects(v)
        for which in ("robot", "hmd"):
            self._post_pose(v, which)

    def _on_event(self, ev: ChangeEvent) -> None:
        """A session change event (called on the session thread, right after the update)."""
        s = self.session
        layer, version = ev.layer, ev.version
        if version <= self._reset_version:
            return  # a grid change: _publish_all already sent every layer at this version
        if layer == "spec" or s.spec != self.spec:
            self._reset_version = version
            reset = frames.reset_frame(version, s.spec)
            self._emit(lambda: self.deltas.broadcast(reset, version))
            self._publish_all()
            return
        if layer in ("robot_pose", "hmd_pose"):
            self._post_pose(version, layer.split("_")[0])
            return
        if layer == "objects":
            self._post_objects(version)
        if layer in ("edits", "objects"):
            self._add(version, layer, None)
        if layer not in LAYERS or ev.window.empty:
            return
        win = ev.window
        full = s.layer(layer)
        part = full[win.slices].copy()
        self._post(Snapshot(version, layer, win, s.spec, full, part, time.time()), delta=True)
        self._add(version, "delta", frames.delta_frame(version, layer, win, part))

    def _add(self, version: int, kind: str, item: Frame | None) -> None:
        """Collect one update's changes into a single ``change`` frame per version."""
        with self._batch_lock:
            b = self._batch.setdefault(version, frames.change_frame(version))
            if item is not None:
                b["deltas"].append(item)
            else:
                b[kind] = True
        if not (self._in_call and threading.get_ident() == self._thread_id):
            self._flush()  # a caller outside the runner: no batch boundary to wait for

    def _flush(self) -> None:
        with self._batch_lock:
            batch, self._batch = self._batch, {}
        for v in sorted(batch):
            text = json.dumps(batch[v], separators=(",", ":"))
            self._emit(lambda t=text, v=v: self.deltas.broadcast(t, v))  # type: ignore[misc]

    def _post(self, snap: Snapshot, delta: bool) -> None:
        self.version = max(self.version, snap.version)
        self.last_event = time.monotonic()
        pub = self.publisher
        if pub is not None:
            self._emit(lambda: pub.layer(snap, delta))

    def _post_objects(self, version: int) -> None:
        geo = frames.objects_geojson(self.session.objects(), self.session.spec)
        text = json.dumps(geo, separators=(",", ":"))
        pub = self.publisher
        if pub is not None:
            self._emit(lambda: pub.objects(version, text))
        obj = frames.objects_frame(version)
        self._emit(lambda: self.deltas.broadcast(obj, version))

    def _post_pose(self, version: int, which: str) -> None:
        s = self.session
        pose = s.robot_pose if which == "robot" else s.hmd_pose
        if pose is None:
            return
        z = 0.0
        if which == "hmd" and s.hmd_pose3 is not None:
            z = float(np.asarray(s.hmd_pose3)[2, 3])
        state = PoseState(which, pose.x, pose.y, pose.yaw, z, self.spec.frame_id, time.time())
        frame = frames.pose_frame(
            version, which, state.x, state.y, state.yaw, z, state.frame_id, state.stamp
        )
        if which == "robot":
            self.robot_pose = frame
        else:
            self.hmd_pose = frame
        pub = self.publisher

        def send() -> None:
            if pub is not None:
                pub.pose(version, state)
            self.deltas.broadcast(frame, version)

        self._emit(send)

    def _emit(self, fn: Callable[[], Any]) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        loop.call_soon_threadsafe(fn)

    # -- for the /ws endpoint --
    async def catch_up(self, since: int | None) -> tuple[int, list[Frame]]:
        """The frames a ``/ws`` client needs first: hello, then deltas since ``since``."""
        return await self.call(frames.catch_up_frames, self.session, since)
