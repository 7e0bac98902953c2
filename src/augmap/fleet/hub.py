"""The session side of the fleet: every agent's layer, its liveness, its place, the composition.

:class:`FleetHub` joins a Zenoh session and listens to every agent (keys in
:mod:`augmap.fleet.wire`). It keeps each agent's layer in the agent's own frame, exactly as the
agent sent it, and composes them into the session:

- **robots**: every placed robot map is carried into one session grid (the lattice of the first
  placed robot, grown with a margin so the session re-homes rarely) and the maps' log-odds are
  fused (:func:`augmap.fleet.compose.fuse`); the result is the session's robot layer. The
  first robot to send a map without a start pose is the reference: its map frame is the
  session frame. A robot with a known start pose (``start_pose`` in its info: its map frame in
  the session frame) is placed by it; any other robot is aligned automatically, map to map,
  against the composite of the placed robots (:mod:`augmap.fleet.align`), and its map enters
  only once an alignment is verified.
- **headsets**: each has its own :class:`~augmap.hmd.alignment.HmdAlignment` (manual from its
  info's ``alignment``, or from marker sightings against a robot's pose; lost tracking holds its
  layer back) and its own undo history; the placed headset layers are fused the same way into
  the session's HMD layer.

Provenance: for the robot and HMD layers the hub keeps which agent weighed most in each cell
(:meth:`FleetHub.owners`), so the augmented map's provenance (robot / HMD / human ...) resolves
to the robot or headset that decided the cell (:meth:`FleetHub.provenance`).

Liveness: an agent is ``live`` while its token ``fleet/alive/<kind>/<id>`` exists. When it
disappears (the process died, was killed, or its machine dropped off), the agent becomes
``stale``: its layer stays in the session as it was last received, and the status says since
when. An agent that comes back is ``live`` again and resends its layer.

All session calls go through ``call`` (the server's session thread); Zenoh callbacks only queue.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.fleet import wire
from augmap.fleet.compose import aligned_bbox, fuse, lattice_spec, sample_into
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec, Window
from augmap.hmd.alignment import HmdAlignment
from augmap.link import msgs
from augmap.typing import I8Array

I16Array = npt.NDArray[np.int16]
Call = Callable[..., Any]

UNDO_BYTES = 32 * 2**20  # per headset: older undo steps are dropped beyond this


def direct_call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Run ``fn`` here (a session used from one thread)."""
    return fn(*args, **kwargs)


@dataclass
class AgentState:
    """What the session knows of one agent."""

    kind: str
    id: str
    live: bool = True
    info: dict[str, Any] | None = None
    spec: GridSpec | None = None
    data: I8Array | None = None
    pose: Pose2 | None = None  # in the agent's frame
    placement: Pose2 | None = None  # session <- agent frame (robots)
    placed_by: str = "pending"
    align_report: dict[str, Any] | None = None
    alignment: HmdAlignment | None = None  # headsets
    undo: list[tuple[Window, I8Array]] = field(default_factory=list)
    undo_bytes: int = 0
    undone: int = 0
    first_seen: float = field(default_factory=time.time)
    last_seen: float = field(default_factory=time.time)
    stale_since: float | None = None
    counts: dict[str, int] = field(
        default_factory=lambda: {"full": 0, "updates": 0, "poses": 0, "rejected": 0, "bytes": 0}
    )
    errors: list[str] = field(default_factory=list)
    map_version: int = 0  # layer messages applied
    composed_version: int = -1  # the map_version the session holds
    aligned_version: int = -1
    resync: bool = False
    stamps: list[float] = field(default_factory=list)  # layer messages not yet composed

    @property
    def name(self) -> str:
        """``kind/id``."""
        return f"{self.kind}/{self.id}"

    def place(self) -> Pose2 | None:
        """session <- agent frame, or None while the agent cannot be placed."""
        if self.kind == "robot":
            return self.placement
        a = self.alignment
        if a is None or not a.tracking or a.current is None:
            return None
        c = a.current
        return Pose2(c.x, c.y, c.yaw)

    def status(self) -> dict[str, Any]:
        """The agent's status (JSON-ready; see ``fleet/session/status``)."""
        p = self.place()
        out: dict[str, Any] = {
            "kind": self.kind,
            "id": self.id,
            "state": "live" if self.live else "stale",
            "stale_since": self.stale_since,
            "last_seen": round(self.last_seen, 3),
            "placed": p is not None,
            "placed_by": self.placed_by,
            "placement": None if p is None else [p.x, p.y, p.yaw],
            "grid": None if self.spec is None else [self.spec.width, self.spec.height],
            "observed_cells": 0 if self.data is None else int((self.data >= 0).sum()),
            "counts": dict(self.counts),
            "map_version": self.map_version,
            "composed_version": self.composed_version,
            "errors": self.errors[-3:],
        }
        if self.pose is not None and p is not None:
            q = p @ self.pose
            out["pose"] = [q.x, q.y, q.yaw]
        if self.kind == "hmd":
            a = self.alignment
            out["tracking"] = None if a is None else a.state.value
            out["undo_steps"] = len(self.undo)
        if self.align_report is not None:
            out["alignment"] = self.align_report
        return out


class FleetHub:
    """See the module doc. ``start()``, ``stop()``, ``status()``, ``undo(kind, id)``.

    Args:
        session: the :class:`~augmap.session.Session`.
        zsession: an open ``zenoh.Session``.
        call: runs a session method on the session's thread.
        compose_period: seconds between compositions while layers change.
        grow_margin: metres of margin when the session's robot grid grows.
        auto_align: align robots without a start pose automatically (else they wait for
            :meth:`place`).
        align_period: seconds between automatic alignment attempts of one robot.
    """

    def __init__(
        self,
        session: Any,
        zsession: Any,
        call: Call = direct_call,
        compose_period: float = 0.3,
        grow_margin: float = 5.0,
        auto_align: bool = True,
        align_period: float = 2.0,
    ) -> None:
        self.session = session
        self.z = zsession
        self.call = call
        self.compose_period = float(compose_period)
        self.grow_margin = float(grow_margin)
        self.auto_align = auto_align
        self.align_period = float(align_period)
        self.agents: dict[tuple[str, str], AgentState] = {}
        self._lock = threading.RLock()
        self._q: queue.Queue[tuple[str, str, str, bytes]] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._align_thread: threading.Thread | None = None
        self._handles: list[Any] = []
        self._dirty = {"robot": False, "hmd": False}
        self._last_compose = 0.0
        self._robot_spec: GridSpec | None = None
        self._robot_names: list[str] = []
        self._robot_owner: I16Array | None = None
        self._hmd_names: list[str] = []
        self._hmd_owner: I16Array | None = None
        self._hmd_spec: GridSpec | None = None
        self._status_pub: Any = None
        self._status_dirty = True
        self.compositions = {"robot": 0, "hmd": 0}
        self.latency: dict[str, deque[float]] = {k: deque(maxlen=20_000) for k in wire.KINDS}
        self.errors: list[str] = []

    # ------------------------------------------------------------------------------------------
    # set-up
    def start(self) -> None:
        """Subscribe to every agent, answer the session queries, start the worker thread."""
        z = self.z
        p = wire.PREFIX

        def queue_sample(sample: Any) -> None:
            try:
                kind, aid, leaf = wire.parse_agent_key(str(sample.key_expr))
            except InputError:
                return
            self._q.put((kind, aid, leaf, sample.payload.to_bytes()))

        def on_alive(sample: Any) -> None:
            try:
                kind, aid, _ = wire.parse_agent_key(str(sample.key_expr))
            except InputError:
                return
            gone = str(sample.kind).upper().endswith("DELETE")
            self._q.put((kind, aid, "gone" if gone else "alive", b""))

        for leaf in ("map", "map_updates", "pose", "info", "marker"):
            self._handles.append(z.declare_subscriber(f"{p}/*/*/{leaf}", queue_sample))
        self._handles.append(
            z.liveliness().declare_subscriber(f"{wire.ALIVE}/**", on_alive, history=True)
        )
        self._handles.append(
            z.declare_queryable(wire.STATUS_KEY, self._answer_status, complete=True)
        )
        for verb in ("undo", "clear"):
            self._handles.append(
                z.declare_queryable(
                    f"{p}/session/{verb}/*/*",
                    lambda q, v=verb: self._answer_command(q, v),
                    complete=True,
                )
            )
        self._status_pub = z.declare_publisher(wire.STATUS_KEY)
        self._thread = threading.Thread(target=self._run, name="augmap-fleet", daemon=True)
        self._thread.start()
        if self.auto_align:
            self._align_thread = threading.Thread(
                target=self._align_loop, name="augmap-fleet-align", daemon=True
            )
            self._align_thread.start()

    def stop(self) -> None:
        """Stop the threads and undeclare everything (the session is left as it is)."""
        self._stop.set()
        for t in (self._thread, self._align_thread):
            if t is not None:
                t.join(10.0)
        for h in [*self._handles, self._status_pub]:
            if h is not None:
                with contextlib.suppress(Exception):
                    h.undeclare()

    def _error(self, a: AgentState | None, text: str) -> None:
        if a is not None:
            a.errors.append(text)
            del a.errors[:-20]
            a.counts["rejected"] += 1
        self.errors.append(text)
        del self.errors[:-50]

    # ------------------------------------------------------------------------------------------
    # the worker
    def _run(self) -> None:
        last_status = 0.0
        while not self._stop.is_set():
            try:
                item = self._q.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                try:
                    self.handle(*item)
                except Exception as e:  # one bad message never stops the hub
                    self._error(self.agents.get(item[:2]), f"{'/'.join(item[:3])}: {e}")
                a = self.agents.get(item[:2])
                if a is not None and a.resync and a.live and self.z is not None:
                    a.resync = False
                    self._fetch(a, ("snapshot",))
            now = time.monotonic()
            if (self._dirty["robot"] or self._dirty["hmd"]) and (
                now - self._last_compose >= self.compose_period
            ):
                self._last_compose = now
                try:
                    self.compose()
                except Exception as e:
                    self._error(None, f"compose: {e}")
            if self._status_dirty and now - last_status >= 0.2:
                last_status = now
                self._status_dirty = False
                with contextlib.suppress(Exception):
                    self._status_pub.put(json.dumps(self.status()))

    def _agent(self, kind: str, aid: str) -> AgentState:
        with self._lock:
            a = self.agents.get((kind, aid))
            if a is None:
                a = AgentState(kind, aid)
                if kind == "hmd":
                    a.alignment = HmdAlignment()
                self.agents[(kind, aid)] = a
            return a

    def handle(self, kind: str, aid: str, leaf: str, payload: bytes) -> None:
        """Apply one message of agent ``kind/aid`` (the worker thread calls it)."""
        a = self._agent(kind, aid)
        a.last_seen = time.time()
        a.counts["bytes"] += len(payload)
        self._status_dirty = True
        if leaf == "gone":
            a.live, a.stale_since = False, time.time()
            return
        if leaf == "alive":
            a.live, a.stale_since = True, None
            if self.z is not None:
                self._fetch(a)
            return
        if leaf == "info":
            self._set_info(a, wire.parse_info(msgs.deserialize(payload, msgs.STRING).data))
        elif leaf == "map":
            spec, data, stamp = msgs.parse_occupancy_grid(payload, wire.topic(kind, aid, "map"))
            self._set_grid(a, spec, data)
            self._stamp(a, stamp)
        elif leaf == "map_updates":
            self._apply_update(a, payload)
        elif leaf == "pose":
            m = msgs.deserialize(payload, msgs.POSE_STAMPED, wire.topic(kind, aid, "pose"))
            q = m.pose.orientation
            yaw = float(np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z)))
            a.pose = Pose2(float(m.pose.position.x), float(m.pose.position.y), yaw)
            a.counts["poses"] += 1
            self._pose_to_session(a)
        elif leaf == "marker" and kind == "hmd":
            self._marker(a, msgs.deserialize(payload, msgs.STRING).data)

    def _fetch(self, a: AgentState, leaves: tuple[str, ...] = ("info", "snapshot")) -> None:
        """Ask a (re)appearing agent for its info and its whole current layer."""
        for leaf in leaves:
            try:
                replies = self.z.get(wire.key(a.kind, a.id, leaf), timeout=3.0)
                for r in replies:
                    if r.ok is None:
                        continue
                    data = r.ok.payload.to_bytes()
                    self.handle(a.kind, a.id, "map" if leaf == "snapshot" else leaf, data)
            except Exception as e:
                self._error(a, f"{a.name}: fetching its {leaf}: {e}")

    def _set_info(self, a: AgentState, info: dict[str, Any]) -> None:
        if info["kind"] != a.kind or info["id"] != a.id:
            raise InputError(f"{a.name}: info names {info['kind']}/{info['id']}")
        first = a.info is None
        a.info = info
        if not first:
            return
        if a.kind == "robot" and info.get("start_pose") is not None:
            a.placement, a.placed_by = Pose2(*info["start_pose"]), "start_pose"
            self._dirty["robot"] = True
        elif a.kind == "hmd" and info.get("alignment") is not None:
            x, y, yaw = info["alignment"]
            assert a.alignment is not None
            a.alignment.set_manual(x, y, yaw)
            a.placed_by = "manual"
            self._dirty["hmd"] = True

    def _remember(self, a: AgentState, win: Window) -> None:
        if a.kind != "hmd" or a.data is None:
            return
        old = a.data[win.slices].copy()
        a.undo.append((win, old))
        a.undo_bytes += old.nbytes
        while a.undo_bytes > UNDO_BYTES and a.undo:
            a.undo_bytes -= a.undo.pop(0)[1].nbytes

    def _set_grid(self, a: AgentState, spec: GridSpec, data: I8Array) -> None:
        with self._lock:
            if a.spec == spec and a.data is not None:
                d = np.argwhere(a.data != data)
                if len(d) == 0:
                    return
                lo, hi = d.min(axis=0), d.max(axis=0) + 1
                win = Window(int(lo[1]), int(lo[0]), int(hi[1]), int(hi[0]))
                self._remember(a, win)
                a.data[win.slices] = data[win.slices]
            else:
                a.spec, a.data = spec, data.copy()
                a.undo, a.undo_bytes = [], 0
            a.counts["full"] += 1
            a.map_version += 1
            self._placed_first_robot(a)
            self._dirty[a.kind] = True

    def _placed_first_robot(self, a: AgentState) -> None:
        if a.kind != "robot" or a.placement is not None:
            return
        if a.info is not None and a.info.get("start_pose") is not None:
            return
        if not any(b.placed_by == "reference" for b in self.agents.values()):
            a.placement, a.placed_by = Pose2(), "reference"

    def _apply_update(self, a: AgentState, payload: bytes) -> None:
        m = msgs.deserialize(payload, msgs.OCCUPANCY_GRID_UPDATE, wire.topic(a.kind, a.id, "u"))
        with self._lock:
            if a.spec is None or a.data is None:
                # before its first full grid: ask for the whole layer again (the reply is made
                # after this update was sent, so it holds it)
                a.counts["early"] = a.counts.get("early", 0) + 1
                a.resync = True
                return
            x, y, w, h = int(m.x), int(m.y), int(m.width), int(m.height)
            if x < 0 or y < 0 or x + w > a.spec.width or y + h > a.spec.height:
                raise InputError(
                    f"{a.name}: update window {x},{y} {w}x{h} outside its "
                    f"{a.spec.width}x{a.spec.height} grid"
                )
            part = np.asarray(m.data, dtype=np.int8)
            if part.size != w * h or ((part < -1) | (part > 100)).any():
                raise InputError(f"{a.name}: update data of {part.size} cells for {w}x{h}")
            win = Window(x, y, x + w, y + h)
            self._remember(a, win)
            a.data[win.slices] = part.reshape(h, w)
            a.counts["updates"] += 1
            a.map_version += 1
            self._stamp(a, msgs.stamp_seconds(m.header.stamp))
            self._dirty[a.kind] = True

    def _marker(self, a: AgentState, text: str) -> None:
        """A headset's marker sighting (``{"robot": R, "T_hmd_marker": 4x4}``) or its tracking
        state (``{"tracking": "lost"}``)."""
        d = json.loads(text)
        assert a.alignment is not None
        if not isinstance(d, dict):
            raise InputError(f"{a.name}/marker: expected a JSON object")
        if d.get("tracking") == "lost":
            a.alignment.mark_lost()
        else:
            r = self.agents.get(("robot", str(d.get("robot"))))
            if r is None or r.pose is None or r.placement is None:
                raise InputError(
                    f"{a.name}/marker: robot {d.get('robot')!r} has no pose in the session yet"
                )
            if d.get("T_robot_marker") is not None:
                a.alignment.marker_on_robot = np.asarray(d["T_robot_marker"], dtype=np.float64)
            a.alignment.from_marker(np.asarray(d["T_hmd_marker"]), r.placement @ r.pose)
            a.placed_by = "marker"
        self._dirty["hmd"] = True

    def _pose_to_session(self, a: AgentState) -> None:
        p = a.place()
        if p is None or a.pose is None:
            return
        q = p @ a.pose
        if a.kind == "robot":
            ref = self._primary_robot()
            if ref is a:
                self.call(self.session.set_robot_pose, q)
        else:
            self.call(self.session.set_hmd_pose, q)

    def _primary_robot(self) -> AgentState | None:
        rs = [r for r in self.agents.values() if r.kind == "robot" and r.placement is not None]
        return min(rs, key=lambda r: r.first_seen) if rs else None

    # ------------------------------------------------------------------------------------------
    # composition
    def _layers(self, kind: str) -> list[tuple[str, GridSpec, I8Array, Pose2]]:
        """(name, spec, copy of the data, placement) of every placed agent of ``kind`` with a
        layer, oldest agent first."""
        out = []
        for a in sorted(self.agents.values(), key=lambda a: (a.first_seen, a.id)):
            p = a.place()
            if a.kind == kind and p is not None and a.spec is not None and a.data is not None:
                out.append((a.name, a.spec, a.data.copy(), p))
        return out

    def _versions(self, kind: str) -> dict[str, int]:
        return {a.name: a.map_version for a in self.agents.values() if a.kind == kind}

    def _stamp(self, a: AgentState, stamp: float) -> None:
        if stamp > 0 and len(a.stamps) < 10_000:
            a.stamps.append(stamp)

    def _mark_composed(self, kind: str, versions: dict[str, int]) -> None:
        now = time.time()
        with self._lock:
            for a in self.agents.values():
                if a.kind == kind and a.name in versions and a.place() is not None:
                    a.composed_version = versions[a.name]
                    self.latency[kind].extend(now - t for t in a.stamps)
                    a.stamps.clear()

    def compose(self) -> None:
        """Fuse the placed layers into the session's robot and HMD layers (what changed)."""
        with self._lock:
            robot = self._dirty["robot"]
            self._dirty["robot"] = False
            layers = self._layers("robot") if robot else []
            versions = self._versions("robot")
        if layers:
            self._compose_robots(layers)
            self._mark_composed("robot", versions)
        spec: GridSpec = self.call(lambda: self.session.spec)
        with self._lock:
            hmd = self._dirty["hmd"] or spec != self._hmd_spec
            self._dirty["hmd"] = False
            hl = self._layers("hmd") if hmd else []
            hversions = self._versions("hmd")
        if hmd and (hl or self._hmd_names):
            self._compose_hmds(spec, hl)
            self._mark_composed("hmd", hversions)
        self._status_dirty = True

    def _compose_robots(self, layers: list[tuple[str, GridSpec, I8Array, Pose2]]) -> None:
        res = layers[0][1].resolution
        boxes = [aligned_bbox(s, p) for _, s, _, p in layers]
        frame = self.call(lambda: self.session.spec.frame_id)
        spec = lattice_spec(boxes, res, self.grow_margin, self._robot_spec, frame)
        full = spec.full_window()
        parts = [sample_into(spec, full, s, d, p) for _, s, d, p in layers]
        data, owner = fuse(parts, spec.shape)
        cur = self.call(lambda: self.session.spec)
        if cur == spec:
            self.call(self.session.set_robot_map, data)
        else:
            self.call(self.session.set_robot_map, data, spec)
        with self._lock:
            self._robot_spec = spec
            self._robot_names = [n for n, *_ in layers]
            self._robot_owner = owner
        self.compositions["robot"] += 1

    def _compose_hmds(
        self, spec: GridSpec, layers: list[tuple[str, GridSpec, I8Array, Pose2]]
    ) -> None:
        full = spec.full_window()
        parts = [sample_into(spec, full, s, d, p) for _, s, d, p in layers]
        data, owner = fuse(parts, spec.shape)
        self.call(self.session.set_hmd_layer, data)
        with self._lock:
            self._hmd_spec = spec
            self._hmd_names = [n for n, *_ in layers]
            self._hmd_owner = owner
        self.compositions["hmd"] += 1

    # ------------------------------------------------------------------------------------------
    # provenance
    def owners(self, layer: str) -> tuple[list[str], I16Array | None]:
        """(agent names, per-cell index into them or -1) of the ``robot`` or ``hmd`` layer, on
        the grid it was last composed on."""
        with self._lock:
            if layer == "robot":
                return list(self._robot_names), self._robot_owner
            if layer == "hmd":
                return list(self._hmd_names), self._hmd_owner
        raise InputError(f"layer must be robot or hmd, got {layer!r}")

    def provenance(self) -> tuple[list[str], I16Array]:
        """(names, per-cell index) of the agent that decided each cell of the augmented map:
        the robot or headset that weighed most where the merge took the robot or HMD layer;
        ``-1`` where a human, an object, a live obstacle, or nothing decided it."""
        from augmap.merge.policy import Source

        prov = np.asarray(self.call(self.session.provenance))
        out = np.full(prov.shape, -1, dtype=np.int16)
        names: list[str] = []
        for layer, src in (("robot", Source.ROBOT), ("hmd", Source.HMD)):
            n, own = self.owners(layer)
            if own is None or own.shape != prov.shape:
                continue
            sel = (prov == src) & (own >= 0)
            out[sel] = own[sel] + len(names)
            names += n
        return names, out

    # ------------------------------------------------------------------------------------------
    # undo, placing by hand
    def undo(self, kind: str, aid: str, steps: int = 1) -> dict[str, Any]:
        """Undo the agent's last ``steps`` layer changes (headsets keep an undo history)."""
        with self._lock:
            a = self.agents.get((kind, aid))
            if a is None:
                raise InputError(f"no agent {kind}/{aid}")
            if a.kind != "hmd":
                raise InputError(f"{a.name}: only headset layers keep an undo history")
            n = 0
            while n < steps and a.undo and a.data is not None:
                win, old = a.undo.pop()
                a.undo_bytes -= old.nbytes
                a.data[win.slices] = old
                n += 1
            a.undone += n
            self._dirty["hmd"] = self._dirty["hmd"] or n > 0
        self._last_compose = 0.0
        return {**a.status(), "undone": n}

    def clear(self, kind: str, aid: str) -> dict[str, Any]:
        """Drop everything the agent sent: its layer leaves the session (it may send again)."""
        with self._lock:
            a = self.agents.get((kind, aid))
            if a is None:
                raise InputError(f"no agent {kind}/{aid}")
            if a.data is not None:
                a.data[:] = -1
            a.undo, a.undo_bytes = [], 0
            self._dirty[a.kind] = True
        self._last_compose = 0.0
        return a.status()

    def place(self, kind: str, aid: str, pose: Pose2, how: str = "manual") -> None:
        """Place a robot's map frame (or a headset's world frame) in the session frame."""
        with self._lock:
            a = self._agent(kind, aid)
            if kind == "robot":
                a.placement, a.placed_by = pose, how
            else:
                assert a.alignment is not None
                a.alignment.set_manual(pose.x, pose.y, pose.yaw)
                a.placed_by = how
            self._dirty[kind] = True

    def wait_composed(self, timeout: float = 10.0) -> bool:
        """Block until queued messages are handled and composed (tests, tools)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._q.empty() and not any(self._dirty.values()):
                time.sleep(0.1)
                if self._q.empty() and not any(self._dirty.values()):
                    return True
            time.sleep(0.05)
        return False

    # ------------------------------------------------------------------------------------------
    # automatic alignment (robots without a start pose)
    def _align_loop(self) -> None:
        last: dict[str, float] = {}
        while not self._stop.wait(0.2):
            with self._lock:
                todo = [
                    a
                    for a in self.agents.values()
                    if a.kind == "robot"
                    and a.placement is None
                    and a.data is not None
                    and a.map_version != a.aligned_version
                    and time.monotonic() - last.get(a.name, -1e9) >= self.align_period
                ]
            for a in todo:
                last[a.name] = time.monotonic()
                try:
                    self.try_align(a)
                except Exception as e:
                    self._error(a, f"{a.name}: alignment: {e}")

    def try_align(self, a: AgentState) -> bool:
        """Align robot ``a``'s map against the composite of the placed robots; place it when
        the alignment is verified. True when placed."""
        from augmap.fleet.align import align_maps

        with self._lock:
            placed = self._layers("robot")
            if not placed or a.spec is None or a.data is None:
                return False
            qspec, qdata, version = a.spec, a.data.copy(), a.map_version
        res = placed[0][1].resolution
        boxes = [aligned_bbox(s, p) for _, s, _, p in placed]
        spec = lattice_spec(boxes, res, 1.0, None)
        full = spec.full_window()
        ref, _ = fuse([sample_into(spec, full, s, d, p) for _, s, d, p in placed], spec.shape)
        result = align_maps(spec, ref, qspec, qdata)
        with self._lock:
            a.aligned_version = version
            a.align_report = result.report()
            if result.accepted and a.placement is None:
                a.placement, a.placed_by = result.pose, "auto"
                self._dirty["robot"] = True
            self._status_dirty = True
        return result.accepted

    # ------------------------------------------------------------------------------------------
    # status and commands
    def status(self) -> dict[str, Any]:
        """Every agent's status (see :meth:`AgentState.status`) and the hub's counters."""
        with self._lock:
            agents = [a.status() for a in sorted(self.agents.values(), key=lambda a: a.name)]
            names, own = self._robot_names, self._robot_owner
            hn, ho = self._hmd_names, self._hmd_owner
        cells: dict[str, int] = {}
        for n, o in ((names, own), (hn, ho)):
            if o is not None:
                counts = np.bincount(o[o >= 0].ravel(), minlength=len(n))
                cells.update({nm: int(c) for nm, c in zip(n, counts, strict=False)})
        for s in agents:
            s["owned_cells"] = cells.get(f"{s['kind']}/{s['id']}", 0)
        lat: dict[str, Any] = {}
        for k, v in self.latency.items():
            arr = np.asarray(v, dtype=np.float64)
            lat[k] = {"n": int(arr.size)}
            if arr.size:
                lat[k]["p50"] = round(float(np.percentile(arr, 50)), 4)
                lat[k]["p99"] = round(float(np.percentile(arr, 99)), 4)
        return {
            "agents": agents,
            "latency": lat,
            "compositions": dict(self.compositions),
            "errors": self.errors[-5:],
            "time": time.time(),
        }

    def _answer_status(self, query: Any) -> None:
        query.reply(wire.STATUS_KEY, json.dumps(self.status()))

    def _answer_command(self, query: Any, verb: str) -> None:
        parts = str(query.key_expr).split("/")
        try:
            kind, aid = wire.check_kind(parts[-2]), wire.check_id(parts[-1])
            out = self.undo(kind, aid) if verb == "undo" else self.clear(kind, aid)
            out["ok"] = True
        except InputError as e:
            out = {"ok": False, "error": str(e)}
        query.reply(query.key_expr, json.dumps(out))
