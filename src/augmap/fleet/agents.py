"""Agents as processes: a robot's SLAM and a headset's virtual 3D LiDAR, each publishing its
layer changes and pose over Zenoh (keys in :mod:`augmap.fleet.wire`).

:class:`AgentLink` is what both have in common: the Zenoh session (a
:class:`~augmap.link.zenoh_link.ZenohLink` with bridge keys), the liveliness token, the info
queryable, and a :class:`LayerSender` that turns successive versions of the agent's layer into
one full ``OccupancyGrid`` when the grid itself changes (it grew) and ``OccupancyGridUpdate``
windows otherwise, and answers ``snapshot`` queries with the current layer.

:class:`RobotAgent` maps a log or bag (CARMEN or ROS 1/2, read by :mod:`augmap.slam.run`) in
log time divided by ``rate``, rendering the map every ``map_period`` seconds as the live SLAM
does (:class:`~augmap.link.live.RobotMapRenderer`); :func:`live_robot` maps live scans from the
robot's own topics instead (:class:`~augmap.link.live.LiveSlam`). :class:`HmdAgent` sweeps a
mesh from each head pose of a path at ``rate`` sweeps per second.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.fleet import wire
from augmap.geometry import Pose2, pose3_to_pose2
from augmap.grid.spec import GridSpec, Window
from augmap.link import msgs
from augmap.link.zenoh_link import ZenohLink, ZenohOptions
from augmap.typing import I8Array

Progress = Callable[[str], None]


def _diff_window(a: I8Array, b: I8Array) -> Window | None:
    d = a != b
    rows = np.flatnonzero(d.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(d[rows[0] : rows[-1] + 1].any(axis=0))
    return Window(int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


class LayerSender:
    """Publishes one agent layer as full grids and update windows; answers snapshots."""

    def __init__(self, link: AgentLink) -> None:
        self.link = link
        k, a = link.kind, link.agent_id
        self._full = link.zenoh.advertise(wire.topic(k, a, "map"), msgs.OCCUPANCY_GRID)
        self._upd = link.zenoh.advertise(
            wire.topic(k, a, "map_updates"), msgs.OCCUPANCY_GRID_UPDATE
        )
        self._lock = threading.Lock()
        self.spec: GridSpec | None = None
        self.data: I8Array | None = None
        self.counts = {"full": 0, "updates": 0, "cells": 0}
        self._snap = link.zenoh.session.declare_queryable(
            wire.key(k, a, "snapshot"), self._answer, complete=True
        )

    def _answer(self, query: Any) -> None:
        with self._lock:
            spec, data = self.spec, self.data
            payload = None if spec is None or data is None else msgs.occupancy_grid(data, spec, 0)
        if payload is not None:
            query.reply(query.key_expr, payload)

    def send(self, spec: GridSpec, data: I8Array, window: Window | None = None) -> None:
        """Publish ``data`` (the whole current layer on ``spec``); ``window``: where it changed
        since the last call (None: found by comparing with what was sent)."""
        now = time.time()
        with self._lock:
            if self.spec != spec or self.data is None:
                self.spec, self.data = spec, data.copy()
                payload = msgs.occupancy_grid(data, spec, now)
                full = True
            else:
                win = _diff_window(self.data, data) if window is None else window
                if win is None or win.empty:
                    return
                self.data[win.slices] = data[win.slices]
                part = data[win.slices]
                payload = msgs.occupancy_grid_update(part, win.ix0, win.iy0, spec.frame_id, now)
                full = False
        if full:
            self._full.put(payload)
            self.counts["full"] += 1
        else:
            self._upd.put(payload)
            self.counts["updates"] += 1
            self.counts["cells"] += int(part.size)

    def close(self) -> None:
        """Stop answering snapshot queries."""
        with contextlib.suppress(Exception):
            self._snap.undeclare()


class AgentLink:
    """One agent's Zenoh presence: session, liveliness token, info, layer sender, pose."""

    def __init__(self, kind: str, agent_id: str, options: ZenohOptions, info: dict[str, Any]):
        self.kind = wire.check_kind(kind)
        self.agent_id = wire.check_id(agent_id)
        self.zenoh = ZenohLink(options)
        s = self.zenoh.session
        self.info = {
            "kind": kind,
            "id": agent_id,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            **info,
        }
        text = json.dumps(self.info)
        wire.parse_info(text)  # what the session will check
        self._info_pub = self.zenoh.advertise(wire.topic(kind, agent_id, "info"), msgs.STRING)
        self._info_q = s.declare_queryable(
            wire.key(kind, agent_id, "info"),
            lambda q: q.reply(q.key_expr, msgs.string(text)),
            complete=True,
        )
        self.layer = LayerSender(self)
        self._pose = self.zenoh.advertise(wire.topic(kind, agent_id, "pose"), msgs.POSE_STAMPED)
        self._token = s.liveliness().declare_token(wire.alive_key(kind, agent_id))
        self._info_pub.put(msgs.string(text))

    def send_pose(self, pose: Pose2, frame: str, z: float = 0.0) -> None:
        """The agent's pose in its own frame."""
        self._pose.put(msgs.pose_stamped(pose, frame, time.time(), z))

    def put_string(self, leaf: str, text: str) -> None:
        """A JSON message on ``fleet/<kind>/<id>/<leaf>``."""
        self.zenoh.advertise(wire.topic(self.kind, self.agent_id, leaf), msgs.STRING).put(
            msgs.string(text)
        )

    def close(self) -> None:
        """Withdraw the token and the queryables, close the Zenoh session."""
        for h in (self._token, self._info_q):
            with contextlib.suppress(Exception):
                h.undeclare()
        self.layer.close()
        self.zenoh.close()


def _pace(t0: float, stamp0: float, stamp: float, rate: float) -> None:
    if rate <= 0:
        return
    wait = t0 + (stamp - stamp0) / rate - time.monotonic()
    if wait > 0:
        time.sleep(wait)


class RobotAgent:
    """SLAM on one robot's scans (a log or bag), its map and pose published as they change.

    Args:
        link: the agent's Zenoh presence (kind ``robot``).
        scans: the scans, in log order.
        rate: log-time speed-up (1 = real time, 0 = as fast as possible).
        map_period: wall seconds between map renders.
        config: SLAM configuration; resolution: map cell size (default the config's).
    """

    def __init__(
        self,
        link: AgentLink,
        scans: Sequence[Any],
        rate: float = 1.0,
        map_period: float = 1.0,
        config: Any = None,
        resolution: float | None = None,
    ) -> None:
        from augmap.link.live import RobotMapRenderer
        from augmap.slam.config import SlamConfig
        from augmap.slam.mapper import Mapper

        if not scans:
            raise InputError("the robot agent has no scans to map")
        self.link = link
        self.scans = scans
        self.rate = float(rate)
        self.map_period = float(map_period)
        self.config = config or SlamConfig()
        self.mapper = Mapper(self.config)
        self.frame = f"{link.agent_id}/map"
        self.renderer = RobotMapRenderer(self.config, resolution, frame_id=self.frame)
        self.processed = 0
        self.renders = 0

    def _render(self, pose: Pose2) -> None:
        out = self.renderer.render(self.mapper)
        if out is None:
            return
        spec, data, _ = out
        self.link.layer.send(spec, data)
        self.link.send_pose(pose, self.frame)
        self.renders += 1

    def run(self, progress: Progress | None = None, stop: threading.Event | None = None) -> None:
        """Map every scan (paced), then finish the pose graph and publish the final map."""
        t0 = time.monotonic()
        stamp0 = float(self.scans[0].timestamp)
        last = time.monotonic()
        pose = Pose2()
        for s in self.scans:
            if stop is not None and stop.is_set():
                break
            _pace(t0, stamp0, float(s.timestamp), self.rate)
            pose = self.mapper.add_scan(s)
            self.processed += 1
            if time.monotonic() - last >= self.map_period:
                last = time.monotonic()
                self._render(pose)
                if progress is not None:
                    progress(f"{self.processed}/{len(self.scans)} scans, {self.renders} maps")
        self.mapper.finish()
        self._render(self.mapper.poses[-1] if self.mapper.scans else pose)


class HmdAgent:
    """The virtual 3D LiDAR of one headset: a sweep per head pose, the layer published.

    Args:
        link: the agent's Zenoh presence (kind ``hmd``).
        mesh: the headset's mesh (z up, its world frame).
        heads: (N, 4, 4) head poses in the mesh frame.
        spec: the layer's grid (its frame is the headset's world frame).
        rate: sweeps per second (0 = as fast as possible).
        update_period: wall seconds between layer updates (changes accumulate in between).
    """

    def __init__(
        self,
        link: AgentLink,
        mesh: Any,
        heads: npt.NDArray[np.float64],
        spec: GridSpec,
        config: Any = None,
        rate: float = 30.0,
        update_period: float = 0.1,
        backend: str = "auto",
    ) -> None:
        from augmap.hmd.mesh import make_engine
        from augmap.hmd.sensor import VirtualLidar

        if len(heads) == 0:
            raise InputError("the headset agent has no head poses")
        self.link = link
        self.heads = heads
        self.rate = float(rate)
        self.update_period = float(update_period)
        self.engine = make_engine(mesh, backend)
        self.frame = spec.frame_id
        self.lidar = VirtualLidar(spec, config)
        self.floor = self.lidar.floor_for(mesh)
        self.sweeps = 0
        self.busy_s = 0.0

    def _send(self, win: Window | None) -> None:
        from augmap.grid.occupancy import logodds_to_int8

        data = logodds_to_int8(self.lidar.layer.logodds)
        self.link.layer.send(self.lidar.spec, data, win)

    def run(self, progress: Progress | None = None, stop: threading.Event | None = None) -> None:
        """One sweep per head pose at ``rate``; the layer sent every ``update_period``."""
        t0 = time.monotonic()
        dirty: Window | None = None
        last = -math.inf
        self._send(None)
        for i, h in enumerate(self.heads):
            if stop is not None and stop.is_set():
                break
            _pace(t0, 0.0, i, self.rate)
            c0 = time.perf_counter()
            w = self.lidar.observe(self.engine, h, floor_z=self.floor)
            self.busy_s += time.perf_counter() - c0
            self.sweeps += 1
            if not w.empty:
                dirty = w.union(dirty)
            self.link.send_pose(pose3_to_pose2(h), self.frame, float(h[2, 3]))
            if dirty is not None and time.monotonic() - last >= self.update_period:
                last = time.monotonic()
                self._send(dirty)
                dirty = None
                if progress is not None:
                    progress(f"{self.sweeps}/{len(self.heads)} sweeps")
        if dirty is not None:
            self._send(dirty)


def live_robot(
    link: AgentLink,
    scan_topic: str,
    odom_topic: str,
    map_period: float,
    resolution: float | None,
    progress: Progress | None = None,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """SLAM on the robot's live topics (scan, odometry, TF) until ``stop`` or Ctrl-C."""
    from augmap.link.ingest import Frames, ScanIngest
    from augmap.link.live import LiveSlam, MapUpdate

    frame = f"{link.agent_id}/map"
    ingest = ScanIngest(Frames())
    z = link.zenoh

    def sink(u: MapUpdate) -> None:
        link.layer.send(u.spec, u.data)
        link.send_pose(u.robot_pose, frame)

    slam = LiveSlam(ingest, sink, map_period=map_period, resolution=resolution, frame_id=frame)
    z.subscribe(odom_topic, msgs.ODOMETRY, lambda t, d: ingest.add_odometry_cdr(d, t))
    z.subscribe("/tf", msgs.TF_MESSAGE, lambda t, d: ingest.add_tf_cdr(d, t))
    z.subscribe(
        "/tf_static", msgs.TF_MESSAGE, lambda t, d: ingest.add_tf_cdr(d, t, static=True), True
    )

    def on_scan(t: str, d: bytes) -> None:
        ingest.add_scan_cdr(d, t)

    z.subscribe(scan_topic, msgs.LASER_SCAN, on_scan)
    slam.start()
    ev = stop or threading.Event()
    try:
        while not ev.wait(1.0):
            ingest.poll()
            if progress is not None:
                progress(f"{slam.processed} scans, {slam.renders} maps")
    except KeyboardInterrupt:
        pass
    finally:
        ingest.flush()
        slam.wait_idle(10.0)
        slam.stop()
    return {"id": link.agent_id, "scans": slam.processed, "renders": slam.renders}
