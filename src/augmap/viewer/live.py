"""The live session in Foxglove: the SDK's WebSocket server next to ``augmap serve``.

:class:`FoxgloveLive` binds a Foxglove WebSocket server (the SDK's, protocol
``foxglove.websocket.v1``) and, optionally, an MCAP recording to one context, publishes the
session on :class:`~augmap.viewer.channels.Channels` and, when writing is enabled, turns what
Foxglove clients publish into session changes:

- ``/augmap/edit/<action>`` (``occupy``, ``free``, ``unknown``, ``keepout``, ``clear``):
  ``geometry_msgs/PolygonStamped`` or ``Polygon`` (JSON) becomes a polygon edit;
  ``geometry_msgs/PointStamped`` (the 3D panel's "Publish point" tool) adds a corner, and a point
  within :attr:`FoxgloveLive.close_distance` of the first corner closes the polygon;
- ``/augmap/edits``: augmap's own edit JSON (one edit or ``{"edits": [...]}``);
- ``/initialpose`` (``PoseWithCovarianceStamped``, the "Publish pose estimate" tool) sets the
  robot pose; ``/goal_pose`` (``PoseStamped``, "Publish pose") plans from it and publishes the path;
- services ``/augmap/undo``, ``/augmap/redo`` (``{"author": ...}`` optional) and
  ``/augmap/plan`` (``{"start": [x, y]?, "goal": [x, y]}``), JSON requests and responses.

Foxglove's protocol carries no credentials, and any web page may open a WebSocket to loopback,
so the server is read-only unless ``write=True``, and writing is refused on a host other than
loopback (see ``augmap serve --foxglove-write``). Bad client messages are answered with a status
message to that server's clients; they never raise into the SDK.
"""

from __future__ import annotations

import ipaddress
import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
from foxglove import Capability, Context, MessageSchema, Schema, Service, ServiceSchema
from foxglove.websocket import Client, ClientChannel, ServerListener, StatusLevel

from augmap.errors import AugmapError, InputError
from augmap.geometry import Pose2, quat_to_yaw
from augmap.jsonio import loads_bounded
from augmap.lifespan import LifespanHooks
from augmap.viewer import messages as m
from augmap.viewer.channels import Channels, SessionPublisher

log = logging.getLogger("augmap.foxglove")

EDIT_ACTIONS = ("occupy", "free", "unknown", "keepout", "clear")
MAX_MESSAGE_BYTES = 1 << 20
MAX_POLYGON_POINTS = 1000
UNDO_SCHEMA = b'{"type": "object", "properties": {"author": {"type": "string"}}}'
PLAN_SCHEMA = (
    b'{"type": "object", "properties": {"start": {"type": "array", "items": {"type": "number"}}, '
    b'"goal": {"type": "array", "items": {"type": "number"}}}, "required": ["goal"]}'
)
RESULT_SCHEMA = b'{"type": "object"}'

Planner = Callable[[tuple[float, float], tuple[float, float]], list[tuple[float, float]]]


def is_loopback(host: str) -> bool:
    """Whether ``host`` names the loopback interface (127.0.0.0/8, ::1 or localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _xy(obj: Any, where: str) -> tuple[float, float]:
    if isinstance(obj, dict):
        vals = (obj.get("x"), obj.get("y"))
    elif isinstance(obj, list | tuple) and len(obj) >= 2:
        vals = (obj[0], obj[1])
    else:
        raise InputError(f"{where}: expected a point {{x, y}} or [x, y]")
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InputError(f"{where}: coordinates must be finite numbers, got {v!r}")
        out.append(float(v))
    return out[0], out[1]


def _pose_yaw(msg: dict[str, Any], where: str) -> Pose2:
    pose = msg.get("pose", msg)
    if isinstance(pose, dict) and "pose" in pose:  # PoseWithCovariance
        pose = pose["pose"]
    if not isinstance(pose, dict) or "position" not in pose:
        raise InputError(f"{where}: expected a pose with 'position'")
    x, y = _xy(pose["position"], f"{where}.position")
    q = pose.get("orientation") or {"x": 0, "y": 0, "z": 0, "w": 1}
    try:
        qv = [float(q[k]) for k in ("x", "y", "z", "w")]
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}.orientation: expected a quaternion {{x, y, z, w}}") from None
    if not all(math.isfinite(v) for v in qv) or sum(v * v for v in qv) < 1e-12:
        raise InputError(f"{where}.orientation: expected a finite, non-zero quaternion")
    return Pose2(x, y, quat_to_yaw(qv))


@dataclass
class _Draft:
    """Corners of a polygon a client is clicking, per (client, channel)."""

    points: list[tuple[float, float]] = field(default_factory=list)


class _Listener(ServerListener):
    def __init__(self, live: FoxgloveLive) -> None:
        self.live = live

    def on_subscribe(self, client: Client, channel: Any) -> None:
        self.live._on_subscribe(channel.topic)

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        self.live._client_channels[(client.id, channel.id)] = str(channel.topic)

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        self.live._client_channels.pop((client.id, client_channel_id), None)
        self.live._drafts.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        topic = self.live._client_channels.get((client.id, client_channel_id), "")
        try:
            self.live.handle_client_message(client.id, client_channel_id, topic, data)
        except AugmapError as e:
            self.live.status(f"{topic}: {e}", StatusLevel.Warning)
        except Exception as e:  # a client message must never take the server down
            log.exception("foxglove client message on %s", topic)
            self.live.status(f"{topic}: internal error: {type(e).__name__}", StatusLevel.Error)


class FoxgloveLive:
    """A Foxglove WebSocket server (and optional MCAP recording) following a session.

    Args:
        session: the :class:`~augmap.session.Session`.
        host, port: where to listen (port 0 picks a free one; see :attr:`port`).
        write: accept client publishing and the undo/redo/plan services (loopback only).
        record: also write every message to this MCAP file.
        planner: ``(start, goal) -> points`` for ``/goal_pose`` and ``/augmap/plan``; by default
            A* on the session's costmap.
        rate_hz: how often changes are flushed to clients.
        full_interval: the least time (s) between two whole-map messages.
        duty: the largest share of time whole-map messages may take (see
            :class:`~augmap.viewer.channels.SessionPublisher`).
    """

    close_distance = 0.25  # m: a clicked point this near the first corner closes the polygon
    scan_hz = 20.0  # the most scans per second shown on /scan

    def __init__(
        self,
        session: Any,
        host: str = "127.0.0.1",
        port: int = 8766,
        write: bool = False,
        record: str | Path | None = None,
        planner: Planner | None = None,
        rate_hz: float = 10.0,
        full_interval: float = 1.0,
        duty: float = 0.1,
    ) -> None:
        if write and not is_loopback(host):
            raise InputError(
                f"Foxglove writing is only offered on loopback: the Foxglove protocol carries no "
                f"credentials, so edits from {host!r} could not be authenticated"
            )
        if not (0 < rate_hz <= 1000):
            raise InputError(f"rate_hz must be in (0, 1000], got {rate_hz!r}")
        self.session = session
        self.write = bool(write)
        self.planner = planner or self._astar
        self.context = Context()
        self._client_channels: dict[tuple[int, int], str] = {}
        self._drafts: dict[tuple[int, int], _Draft] = {}
        self._mesh_message: tuple[Any, Any, Any] | None = None
        self._hmd: Any = None
        self._hmd_key: tuple[int, bytes | None] | None = None
        self._last_scan = -1e9
        self._recording = (
            foxglove.open_mcap(str(record), allow_overwrite=True, context=self.context)
            if record is not None
            else None
        )
        self.channels = Channels(self.context)
        self.publisher = SessionPublisher(
            session, self.channels, full_interval=full_interval, duty=duty
        )
        caps = [Capability.ClientPublish, Capability.Services] if self.write else []
        self.server = foxglove.start_server(
            name="augmap",
            host=host,
            port=port,
            capabilities=caps,
            supported_encodings=["json"],
            server_listener=_Listener(self),
            services=self._services() if self.write else None,
            context=self.context,
        )
        self.port = int(self.server.port)
        self._stop = threading.Event()
        self._period = 1.0 / rate_hz
        self.publisher.attach()
        self.publisher.flush(force=True)
        self._thread = threading.Thread(target=self._run, name="augmap-foxglove", daemon=True)
        self._thread.start()

    # -- lifecycle -----------------------------------------------------------------------------
    def follow_hmd(self, hmd: Any) -> None:
        """Show a headset's mesh (``hmd.mesh``, a trimesh) placed by its current alignment
        (``hmd.alignment.current.matrix()``, headset -> map); re-sent when either changes."""
        self._hmd = hmd

    def on_scan(self, scan: Any) -> None:
        """Show a robot link's scan on ``/scan`` (in the ``laser`` frame of ``/tf``), at most
        ``scan_hz`` per second; ``scan`` has ``ranges``, ``angle_min``, ``angle_increment``,
        ``range_max`` and ``stamp`` (s), as :class:`augmap.link.msgs.Scan`."""
        now = time.monotonic()
        if now - self._last_scan < 1.0 / self.scan_hz:
            return
        self._last_scan = now
        t_ns = int(round(float(scan.stamp) * 1e9))
        msg = m.laser_scan(
            "laser", scan.ranges, scan.angle_min, scan.angle_increment, t_ns, scan.range_max
        )
        self.channels.scan.log(msg)

    def _hmd_changed(self) -> None:
        hmd = self._hmd
        mesh = getattr(hmd, "mesh", None)
        if mesh is None:
            return
        cur = hmd.alignment.current
        matrix = None if cur is None else cur.matrix()
        key = (id(mesh), None if matrix is None else matrix.tobytes())
        if key != self._hmd_key:
            self._hmd_key = key
            self.set_mesh(mesh.vertices, mesh.faces, matrix)

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            try:
                self.publisher.flush()
                if self._hmd is not None:
                    self._hmd_changed()
            except Exception:  # keep publishing after a failed flush; say why once per failure
                log.exception("foxglove publish")

    def close(self) -> None:
        """Stop the server and finish the recording (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.publisher.detach()
        try:
            self.publisher.flush(force=True)
        finally:
            self.server.stop()
            if self._recording is not None:
                self._recording.close()

    def __enter__(self) -> FoxgloveLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def status(self, message: str, level: StatusLevel = StatusLevel.Info) -> None:
        """A status banner in every connected Foxglove client."""
        self.server.publish_status(message, level)

    # -- what the session does not hold --------------------------------------------------------
    def set_mesh(self, vertices: Any, faces: Any, transform: Any) -> None:
        """Show the headset's mesh (mesh -> map ``transform``); re-sent to each new subscriber."""
        self._mesh_message = (vertices, faces, transform)
        self.publisher.log_mesh(vertices, faces, transform)

    def _on_subscribe(self, topic: str) -> None:
        # the SDK keeps no latest value: a new subscriber gets the current state
        if topic in ("/augmap/map", "/augmap/scene", "/tf", "/augmap/classes"):
            self.publisher.request_full()
        elif topic == "/hmd/mesh" and self._mesh_message is not None:
            self.publisher.log_mesh(*self._mesh_message)

    # -- client publishing ---------------------------------------------------------------------
    def handle_client_message(
        self, client_id: int, channel_id: int, topic: str, data: bytes
    ) -> None:
        """Apply one message a Foxglove client published (raises InputError when it is bad)."""
        if not self.write:
            raise InputError("this server is read-only (start it with writing enabled)")
        if len(data) > MAX_MESSAGE_BYTES:
            raise InputError(f"message of {len(data)} bytes is over {MAX_MESSAGE_BYTES}")
        msg = loads_bounded(bytes(data), f"{topic} message", max_bytes=MAX_MESSAGE_BYTES)
        if not isinstance(msg, dict):
            raise InputError(f"{topic}: expected a JSON object")
        author = f"foxglove/{client_id}"
        if topic == "/augmap/edits":
            self.session.apply_edits(msg.get("edits", [msg]), author=author)
        elif topic.startswith("/augmap/edit/"):
            self._edit_message(client_id, channel_id, topic.rsplit("/", 1)[-1], msg, author)
        elif topic == "/initialpose":
            self.session.set_robot_pose(_pose_yaw(msg, topic))
        elif topic == "/goal_pose":
            goal = _pose_yaw(msg, topic)
            self.plan(None, (goal.x, goal.y))
        else:
            raise InputError(
                f"unknown topic {topic!r}: publish to /augmap/edit/<action>, /augmap/edits, "
                f"/initialpose or /goal_pose"
            )

    def _edit_message(
        self, client_id: int, channel_id: int, action: str, msg: dict[str, Any], author: str
    ) -> None:
        if action not in EDIT_ACTIONS:
            raise InputError(f"edit action {action!r} is not one of {', '.join(EDIT_ACTIONS)}")
        poly = msg.get("polygon", msg)
        if isinstance(poly, dict) and "points" in poly:
            pts = poly["points"]
            if not isinstance(pts, list) or not 3 <= len(pts) <= MAX_POLYGON_POINTS:
                raise InputError(f"polygon: needs 3 to {MAX_POLYGON_POINTS} points")
            xy = [_xy(p, f"polygon.points[{k}]") for k, p in enumerate(pts)]
            self._apply_polygon(action, xy, author)
            return
        if "point" in msg:
            p = _xy(msg["point"], "point")
            draft = self._drafts.setdefault((client_id, channel_id), _Draft())
            if len(draft.points) >= 3 and math.dist(p, draft.points[0]) <= self.close_distance:
                pts, draft.points = draft.points, []
                self._apply_polygon(action, pts, author)
                return
            if len(draft.points) >= MAX_POLYGON_POINTS:
                draft.points = []
                raise InputError(f"polygon: more than {MAX_POLYGON_POINTS} corners; started over")
            draft.points.append(p)
            self.status(
                f"{action}: corner {len(draft.points)} at ({p[0]:.2f}, {p[1]:.2f}); click the "
                f"first corner again to close"
            )
            return
        raise InputError("expected a PolygonStamped/Polygon ('polygon' or 'points') or 'point'")

    def _apply_polygon(self, action: str, pts: list[tuple[float, float]], author: str) -> None:
        edit = {"op": "polygon", "action": action, "points": [list(p) for p in pts]}
        ids = self.session.apply_edits([edit], author=author)
        self.status(f"{action}: polygon edit #{ids[0]} with {len(pts)} corners")

    # -- planning ------------------------------------------------------------------------------
    def _astar(
        self, start: tuple[float, float], goal: tuple[float, float]
    ) -> list[tuple[float, float]]:
        from augmap.nav.astar import plan

        path = plan(self.session.costmap(), self.session.spec, start, goal, smooth=True)
        return [(float(x), float(y)) for x, y in path.points]

    def plan(
        self, start: tuple[float, float] | None, goal: tuple[float, float]
    ) -> list[tuple[float, float]]:
        """Plan from ``start`` (or the robot pose) to ``goal`` and publish the path."""
        if start is None:
            pose = self.session.robot_pose
            if pose is None:
                raise InputError("no robot pose yet: publish /initialpose or give 'start'")
            start = (pose.x, pose.y)
        points = self.planner(start, goal)
        self.publisher.set_path(points)
        return points

    # -- services ------------------------------------------------------------------------------
    def _services(self) -> list[Service]:
        def schema(name: str, data: bytes) -> MessageSchema:
            return MessageSchema(
                encoding="json", schema=Schema(name=name, encoding="jsonschema", data=data)
            )

        def service(
            name: str, request: bytes, fn: Callable[[dict[str, Any]], dict[str, Any]]
        ) -> Service:
            def handler(req: Any) -> bytes:
                return json.dumps(self._call(name, fn, bytes(req.payload), req.client_id)).encode()

            return Service(
                name=name,
                schema=ServiceSchema(
                    name=name,
                    request=schema(f"{name}.Request", request),
                    response=schema(f"{name}.Response", RESULT_SCHEMA),
                ),
                handler=handler,
            )

        def undo(args: dict[str, Any]) -> dict[str, Any]:
            return self._undo_redo("undo", args)

        def redo(args: dict[str, Any]) -> dict[str, Any]:
            return self._undo_redo("redo", args)

        def plan(args: dict[str, Any]) -> dict[str, Any]:
            goal = _xy(args.get("goal"), "goal")
            start = _xy(args["start"], "start") if args.get("start") is not None else None
            points = self.plan(start, goal)
            length = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
            return {"points": [list(p) for p in points], "length_m": length}

        return [
            service("/augmap/undo", UNDO_SCHEMA, undo),
            service("/augmap/redo", UNDO_SCHEMA, redo),
            service("/augmap/plan", PLAN_SCHEMA, plan),
        ]

    def _call(
        self, name: str, fn: Callable[[dict[str, Any]], dict[str, Any]], payload: bytes, client: int
    ) -> dict[str, Any]:
        try:
            where = f"{name} request"
            args = loads_bounded(payload, where, MAX_MESSAGE_BYTES) if payload.strip() else {}
            if not isinstance(args, dict):
                raise InputError(f"{name}: expected a JSON object")
            return {"ok": True, **fn(args)}
        except AugmapError as e:
            # the SDK turns a raised exception into the client's error message
            raise RuntimeError(f"{name}: {e}") from None

    def _undo_redo(self, which: str, args: dict[str, Any]) -> dict[str, Any]:
        author = args.get("author")
        if author is not None and not isinstance(author, str):
            raise InputError(f"author must be a string, got {type(author).__name__}")
        before = {e["id"]: e["active"] for e in self.session.edits(include_undone=True)}
        getattr(self.session, which)(author)
        after = {e["id"]: e["active"] for e in self.session.edits(include_undone=True)}
        changed = sorted(k for k in after if before.get(k) != after[k])
        return {which: changed, "version": int(self.session.version)}


def wait_for(predicate: Callable[[], bool], timeout: float = 5.0, step: float = 0.02) -> bool:
    """Poll ``predicate`` until it holds or ``timeout`` seconds pass (for callers and tests)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return bool(predicate())


class SessionRecorder:
    """An MCAP recording of a live session without a Foxglove server (``serve --record``)."""

    def __init__(self, session: Any, path: str | Path, rate_hz: float = 10.0) -> None:
        from augmap.viewer.record import Recording

        self.recording = Recording(path, session)
        self._stop = threading.Event()
        self._period = 1.0 / rate_hz
        self._thread = threading.Thread(target=self._run, name="augmap-record", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pub = self.recording.publisher
        while pub is not None and not self._stop.wait(self._period):
            try:
                pub.flush()
            except Exception:
                log.exception("mcap record")

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(timeout=5.0)
            self.recording.close()


def start_viewers(
    session: Any,
    foxglove: bool,
    host: str,
    port: int,
    write: bool,
    record: str | Path | None,
    hmd: Any = None,
    scans: list[Callable[[Any], None]] | None = None,
) -> Callable[[], None]:
    """What ``augmap serve --foxglove / --record`` starts; returns the function that stops it.

    ``hmd``: the server's headset (its mesh is shown on ``/hmd/mesh`` as the alignment places it).
    ``scans``: the robot link's scan listeners (its scans are shown on ``/scan``).
    """
    if not foxglove and record is None:
        return lambda: None
    if record is not None:
        suffix = Path(record).suffix.lower()
        if suffix != ".mcap":
            raise InputError(f"--record {record}: the recording must be an .mcap file")
    if foxglove:
        live = FoxgloveLive(session, host=host, port=port, write=write, record=record)
        if hmd is not None:
            live.follow_hmd(hmd)
        if scans is not None:
            scans.append(live.on_scan)
        log.info("Foxglove: ws://%s:%d (write %s)", host, live.port, "on" if write else "off")

        def stop() -> None:
            if scans is not None and live.on_scan in scans:
                scans.remove(live.on_scan)
            live.close()

        return stop
    rec = SessionRecorder(session, record)  # type: ignore[arg-type]
    return rec.close


class WithViewers(LifespanHooks):
    """ASGI wrapper: start the viewers after the app's start-up, stop them before its shutdown
    (see :mod:`augmap.lifespan`). ``start`` (run off the event loop) returns the stop function."""

    def __init__(self, app: Any, start: Callable[[], Callable[[], None]]) -> None:
        super().__init__(app)
        self._start_viewers = start
        self._stop_viewers: Callable[[], None] | None = None

    async def _start(self) -> None:
        import asyncio

        loop = asyncio.get_running_loop()
        self._stop_viewers = await loop.run_in_executor(None, self._start_viewers)

    async def _stop(self) -> None:
        import asyncio

        stop, self._stop_viewers = self._stop_viewers, None
        if stop is not None:
            await asyncio.get_running_loop().run_in_executor(None, stop)
