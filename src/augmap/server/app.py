"""``augmap serve``: the live collaborative session over HTTP, websockets and rosbridge.

The app is thin: handlers validate input at the boundary (size limits, JSON without NaN, edit
schema, map files), call the :class:`~augmap.session.Session` and format its answers. All session
work runs on one worker thread (:class:`SessionRunner`), so the event loop never blocks on SQLite
or rasterisation and the session sees one caller at a time; the session's change events come back
to the loop as ``/ws`` deltas and rosbridge messages.

Routes (see ``/docs`` and ``/openapi.json``):

- ``GET /healthz``, ``GET /api/map``, ``GET /api/layers/{name}.json|.png``, ``GET /api/costmap``,
  ``GET /api/objects``, ``GET /api/edits``, ``GET /api/export`` (zip);
- ``POST /api/edits``, ``/api/undo``, ``/api/redo``, ``/api/robot/map``, ``/api/robot/pose``,
  ``/api/hmd/mesh``, ``/api/hmd/pose``, ``/api/alignment``, ``/api/plan``;
- websockets ``/ws`` (map deltas) and ``/rosbridge`` (also ``/``, ``/rosbridge/ros1``,
  ``/rosbridge/ros2``): the rosbridge v2 protocol.

Security: a token (``ServerConfig.token``) makes every write require ``Authorization: Bearer
<token>`` (or ``?token=`` for websockets and links); reads stay open. The CLI refuses a
non-loopback host without a token. Token or not, web pages of other origins can neither write
nor open websockets, and a foreign ``Host`` (DNS rebinding) is refused
(:mod:`augmap.server.security`); JSON bodies need ``Content-Type: application/json``. Every
client input is checked before it reaches the session; no client input gets a 5xx answer.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import gc
import hmac
import io
import json
import logging
import math
import tempfile
import threading
import time
import zipfile
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
from fastapi import FastAPI, Request, WebSocket
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field

from augmap.errors import AugmapError, InputError, NotAvailableError, StateError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec, Window
from augmap.jsonio import JsonSyntaxError, loads_bounded
from augmap.server import rosmsg
from augmap.server.rosbridge import Connection, RosbridgeHub, TopicMessage, serve_websocket
from augmap.server.rosmsg import Dialect
from augmap.server.security import OriginGuard, OriginPolicy, is_json_content_type
from augmap.server.ws import DeltaClient, DeltaHub
from augmap.session.store import StorageError

log = logging.getLogger("augmap.server")
T = TypeVar("T")

STATIC_DIR = Path(__file__).resolve().parent / "static"
#: the session's int8 layers the API serves, and the two derived ones
INT8_LAYERS = ("robot", "hmd", "edits", "objects", "dynamic", "augmented")
LAYERS = (*INT8_LAYERS, "keepout", "costmap")
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".stl")


@dataclass(frozen=True)
class ServerConfig:
    """Limits and options of one server.

    Attributes:
        token: writes require it when set (Bearer header, or ``?token=``).
        max_json_bytes: largest JSON request body.
        max_upload_bytes: largest upload (map images, meshes).
        max_edits_per_request: edits in one POST or one rosbridge message.
        max_points_per_edit: vertices of one edit.
        ws_queue: frames a ``/ws`` client may have waiting before it is dropped.
        rosbridge_backlog: messages per (rosbridge connection, topic) before it is dropped.
        send_timeout: seconds one frame may take to leave before the client is dropped.
        rosbridge_dialect: what ``/rosbridge`` speaks when a type string does not say.
        fragment_size: split rosbridge frames longer than this (None: never).
        author: the default author of edits without one.
        allow_origins: web page origins (``http://host:port``) allowed to write besides the
            server's own pages.
        allowed_hosts: host names accepted in ``Host`` besides loopback names.
        check_host: refuse foreign ``Host`` headers (off for a server on a public interface).
        max_map_pixels: largest robot map image or grid accepted (pixels), checked from the
            image header before decoding.
        max_json_depth: deepest nesting of a JSON body.
        rosbridge_topics_per_connection: topics one rosbridge connection may create.
        rosbridge_fragment_bytes: bytes of unfinished fragments one connection may hold.
        rosbridge_queued_bytes: bytes queued for one rosbridge connection before it is dropped.
    """

    token: str | None = None
    max_json_bytes: int = 8 * 1024 * 1024
    max_upload_bytes: int = 64 * 1024 * 1024
    max_edits_per_request: int = 500
    max_points_per_edit: int = 20_000
    ws_queue: int = 512
    rosbridge_backlog: int = 256
    send_timeout: float = 5.0
    rosbridge_dialect: Dialect = "ros2"
    fragment_size: int | None = None
    author: str = "anonymous"
    allow_origins: tuple[str, ...] = ()
    allowed_hosts: tuple[str, ...] = ()
    check_host: bool = True
    max_map_pixels: int = 16_000_000
    max_json_depth: int = 64
    rosbridge_topics_per_connection: int = 256
    rosbridge_fragment_bytes: int = 64 * 1024 * 1024
    rosbridge_queued_bytes: int = 256 * 1024 * 1024

    def __post_init__(self) -> None:
        if self.token is not None and not self.token.strip():
            raise ValueError("the token must not be empty or whitespace")


class ApiError(AugmapError):
    """An HTTP answer other than 200, with its status code."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


# -- request bodies (documented in the OpenAPI schema) --
class EditsBody(BaseModel):
    """``{"edits": [...]}`` in the EDITS.json form (see ``augmap.edits``), or a bare list."""

    model_config = ConfigDict(extra="allow")
    edits: list[dict[str, Any]] = Field(description="edits, oldest first (op, action, shape)")
    author: str | None = Field(default=None, max_length=200)


class UndoBody(BaseModel):
    author: str | None = Field(
        default=None,
        max_length=200,
        description="undo/redo only this author's edits (default: anyone's)",
    )


class PoseBody(BaseModel):
    """A planar pose ``{x, y, yaw}`` (m, rad, map frame) or a geometry_msgs/PoseStamped."""

    model_config = ConfigDict(extra="allow")


class PlanBody(BaseModel):
    goal: tuple[float, float] = Field(description="[x, y] map-frame metres")
    start: tuple[float, float] | None = Field(
        default=None, description="[x, y]; default: the robot's pose"
    )


class AlignmentBody(BaseModel):
    """A marker sighting ``{marker_in_hmd, robot_pose}``, ``{manual}`` or ``{lost}``."""

    model_config = ConfigDict(extra="allow")


# -- the session worker --
@dataclass(frozen=True)
class Snapshot:
    """What a change event turns into, read on the session thread right after the change."""

    version: int
    layer: str
    window: Window
    spec: GridSpec
    full: npt.NDArray[Any] | None  # the whole layer, for the rosbridge topics
    part: npt.NDArray[Any] | None  # the changed window
    stamp: float


class SessionRunner:
    """Runs every session call on one thread and turns its change events into broadcasts.

    Args:
        session: the :class:`augmap.session.Session` (only ever touched on the worker thread).
        deltas: the ``/ws`` fan-out.
        bridge: the rosbridge hub.
    """

    def __init__(self, session: Any, deltas: DeltaHub, bridge: RosbridgeHub) -> None:
        self.session = session
        self.deltas = deltas
        self.bridge = bridge
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="augmap-session")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._unsubscribe: Callable[[], None] | None = None
        self._thread_id: int | None = None
        self.spec: GridSpec = session.spec
        self.version: int = int(session.version)
        self.last_event = time.monotonic()
        self.robot_pose: dict[str, Any] | None = None
        self.hmd_pose: dict[str, Any] | None = None
        self._reset_version = -1
        self._batch: dict[int, dict[str, Any]] = {}
        self._batch_lock = threading.Lock()
        self._in_call = False
        self._expirer: asyncio.Task[None] | None = None
        self._lagger: asyncio.Task[None] | None = None
        self.lag_max = 0.0
        self.lag_stalls = 0

    async def start(self, expire_every: float = 0.25) -> None:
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
        if self._lagger is not None:
            self._lagger.cancel()
        if self._expirer is not None:
            self._expirer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._expirer
        if self._unsubscribe is not None:
            with contextlib.suppress(Exception):
                await self.call(self._unsubscribe)
        await self.call(self._close_session)
        self._pool.shutdown(wait=True)

    def _close_session(self) -> None:
        close = getattr(self.session, "close", None)
        if close is not None:
            close()

    async def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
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
            snap = Snapshot(v, name, full, s.spec, self._layer(name), None, now)
            self._post(snap, delta=False)
        self._post_objects(v)
        self._post_poses(v)

    def _layer(self, name: str) -> npt.NDArray[Any]:
        return np.asarray(self.session.layer(name))

    def _on_event(self, ev: Any) -> None:
        """A session change event (called on the session thread, right after the update)."""
        s = self.session
        layer = str(ev.layer)
        version = int(ev.version)
        if version <= self._reset_version:
            return  # a grid change: _publish_all already sent every layer at this version
        if layer == "spec" or s.spec != self.spec:
            self._reset_version = version
            self._emit(
                lambda: self.deltas.broadcast(
                    {"type": "reset", "version": version, "spec": s.spec.to_dict()}, version
                )
            )
            self._publish_all()
            return
        if layer in ("robot_pose", "hmd_pose"):
            self._post_pose(version, layer)
            return
        if layer == "objects":
            self._post_objects(version)
        if layer in ("edits", "objects"):
            self._add(version, layer, None)
        if layer not in LAYERS:
            return
        win: Window = ev.window
        if win.empty:
            return
        full = self._layer(layer)
        part = full[win.slices].copy()
        self._post(Snapshot(version, layer, win, s.spec, full, part, time.time()), delta=True)
        self._add(version, "delta", delta_frame(version, layer, win, part))

    def _add(self, version: int, kind: str, item: dict[str, Any] | None) -> None:
        """Collect one update's changes into a single ``change`` frame per version."""
        with self._batch_lock:
            b = self._batch.setdefault(
                version, {"type": "change", "version": version, "deltas": []}
            )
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
        self._emit(lambda: self._broadcast(snap, delta))

    def _post_objects(self, version: int) -> None:
        geo = objects_geojson(self.session)
        text = rosmsg.string_msg_json(json.dumps(geo, separators=(",", ":")))
        self._emit(
            lambda: self.bridge.publish("/augmap/objects", TopicMessage(lambda d: text, version))
        )
        self._emit(lambda: self.deltas.broadcast({"type": "objects", "version": version}, version))

    def _post_poses(self, version: int) -> None:
        for attr in ("robot_pose", "hmd_pose"):
            self._post_pose(version, attr)

    def _post_pose(self, version: int, attr: str) -> None:
        pose: Pose2 | None = getattr(self.session, attr, None)
        if pose is None:
            return
        which = "robot" if attr == "robot_pose" else "hmd"
        stamp = time.time()
        z = 0.0
        if which == "hmd":
            m = getattr(self.session, "hmd_pose3", None)
            if m is not None:
                z = float(np.asarray(m)[2, 3])
        frame = {
            "type": "pose",
            "version": version,
            "which": which,
            "x": pose.x,
            "y": pose.y,
            "yaw": pose.yaw,
            "z": z,
            "frame_id": self.spec.frame_id,
            "stamp": stamp,
        }
        setattr(self, attr, frame)
        ps = rosmsg.PoseStamped.planar(pose.x, pose.y, pose.yaw, self.spec.frame_id, stamp, z)
        topic = "/robot/pose" if which == "robot" else "/hmd/pose"
        msg = TopicMessage(
            lambda d: rosmsg.dumps(rosmsg.encode_pose_stamped(ps, d, version)), version
        )

        def send() -> None:
            self.bridge.publish(topic, msg)
            self.deltas.broadcast(frame, version)

        self._emit(send)

    def _emit(self, fn: Callable[[], Any]) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        loop.call_soon_threadsafe(fn)

    # -- on the event loop --
    def _broadcast(self, snap: Snapshot, delta: bool) -> None:
        if snap.full is None:
            return
        topics = LAYER_TOPICS.get(snap.layer)
        if not topics:
            return
        full = snap.full
        occ = snap.layer == "costmap"
        spec, stamp, v = snap.spec, snap.stamp, snap.version

        def render(d: Dialect) -> str:  # lazily: only when someone subscribes
            grid = _costmap_occ(full) if occ else full
            return rosmsg.occupancy_grid_json(grid, spec, stamp, d, seq=v)

        self.bridge.publish(topics[0], TopicMessage(render, v))
        if (
            len(topics) > 1
            and delta
            and snap.part is not None
            and self.bridge.has_subscribers(topics[1])
        ):
            w = snap.window
            part = _costmap_occ(snap.part) if occ else snap.part
            self.bridge.publish(
                topics[1],
                TopicMessage(
                    lambda d: rosmsg.occupancy_grid_update_json(
                        part, w.ix0, w.iy0, spec.frame_id, stamp, d, seq=v
                    ),
                    v,
                ),
            )

    async def catch_up(self, since: int | None) -> tuple[int, list[dict[str, Any]]]:
        """The frames a ``/ws`` client needs first: hello, then deltas since ``since``."""
        return await self.call(self._catch_up, since)

    def _catch_up(self, since: int | None) -> tuple[int, list[dict[str, Any]]]:
        s = self.session
        v = int(s.version)
        spec: GridSpec = s.spec
        frames: list[dict[str, Any]] = [
            {
                "type": "hello",
                "version": v,
                "spec": spec.to_dict(),
                "layers": list(LAYERS),
                "since": since,
                "instance": s.instance,
            }
        ]
        if since is None or since == v:
            return v, frames
        if since > v:  # a client of an earlier run: transient state is gone, refetch
            frames.append({"type": "reset", "version": v, "spec": spec.to_dict()})
            return v, frames
        windows: dict[str, Window] = {}
        try:
            events = s.changes_since(since)
        except (AugmapError, ValueError, KeyError):
            events = None
        if events is None or any(str(ev.layer) == "spec" for ev in events):
            frames.append({"type": "reset", "version": v, "spec": spec.to_dict()})
            return v, frames
        extra: set[str] = set()
        for ev in events:
            name = str(ev.layer)
            if name == "edits":
                extra.add("edits")
            if name == "objects":
                extra.add("objects")
            if name in LAYERS and not ev.window.empty:
                windows[name] = ev.window.union(windows.get(name))
        change: dict[str, Any] = {
            "type": "change",
            "version": v,
            "catch_up": True,
            "deltas": [
                delta_frame(v, name, win, self._layer(name)[win.slices])
                for name, win in windows.items()
            ],
        }
        for name in sorted(extra):
            change[name] = True
        frames.append(change)
        return v, frames


LAYER_TOPICS: dict[str, tuple[str, ...]] = {
    "robot": ("/map",),
    "hmd": ("/hmd_map",),
    "augmented": ("/augmented_map", "/augmented_map_updates"),
    "costmap": ("/costmap", "/costmap_updates"),
    "keepout": ("/keepout_filter_mask",),
}


def _costmap_occ(cost: npt.NDArray[Any]) -> npt.NDArray[np.int8]:
    from augmap.merge.costmap import costmap_to_occupancy_grid

    return costmap_to_occupancy_grid(cost)


def delta_frame(version: int, layer: str, win: Window, part: npt.NDArray[Any]) -> dict[str, Any]:
    """One layer's changed window: cells row-major from (ix0, iy0), base64 of int8/uint8."""
    a = np.ascontiguousarray(part)
    return {
        "layer": layer,
        "window": win.as_list(),
        "dtype": "uint8" if a.dtype == np.uint8 else "int8",
        "data": base64.b64encode(a.tobytes()).decode("ascii"),
    }


def objects_geojson(session: Any) -> dict[str, Any]:
    """The session's objects as a GeoJSON FeatureCollection (map-frame metres, closed rings)."""
    feats = []
    for o in session.objects():
        ring = [list(p) for p in o.polygon]
        if ring[0] != ring[-1]:
            ring.append(list(ring[0]))
        c = np.asarray(o.polygon).mean(axis=0)
        feats.append(
            {
                "type": "Feature",
                "id": o.id,
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {
                    "id": o.id,
                    "class": o.class_name,
                    "label": o.class_name,
                    "action": o.action,
                    "centroid": [float(c[0]), float(c[1])],
                },
            }
        )
    return {"type": "FeatureCollection", "features": feats}


# -- helpers at the HTTP boundary --
def parse_json(raw: bytes | str, where: str = "request body", max_depth: int = 64) -> Any:
    """Bounded JSON (:func:`augmap.jsonio.loads_bounded`): UTF-8, no NaN/Infinity or numbers
    beyond a float, limited nesting, no lone surrogates; 400 for bytes that are not JSON, 422
    for values refused (errors name the line and column, or the field)."""
    try:
        # numbers beyond a float decode as inf: every consumer refuses it naming its field
        return loads_bounded(
            raw, where, max_bytes=len(raw) + 1, max_depth=max_depth, allow_overflow=True
        )
    except JsonSyntaxError as e:
        raise ApiError(400, str(e)) from None
    except InputError as e:
        raise ApiError(422, str(e)) from None


def error_answer(e: BaseException) -> tuple[int, str]:
    """(HTTP status, message) of an exception, the same for REST, ``/ws`` and rosbridge."""
    if isinstance(e, ApiError | StorageError):
        return e.status, str(e)
    if isinstance(e, InputError):
        return 422, str(e)
    if isinstance(e, StateError):
        return 409, str(e)
    if isinstance(e, NotAvailableError):
        return 501, str(e)
    if isinstance(e, AugmapError):
        return 400, str(e)
    if isinstance(e, RecursionError):
        return 422, "input nested too deeply"
    if isinstance(e, ValueError | OverflowError):
        return 422, f"invalid value: {str(e)[:200]}"
    if isinstance(e, MemoryError):
        return 413, "the request needs more memory than the server has"
    raise e


def require_json_content(request: Request) -> None:
    """415 unless the body is declared JSON (browsers send text/plain across origins freely)."""
    ctype = request.headers.get("content-type")
    if not is_json_content_type(ctype):
        raise ApiError(
            415,
            f"expected a JSON body with Content-Type: application/json, got "
            f"{(ctype or 'no Content-Type')[:80]!r}",
        )


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 as soon as it passes ``limit`` bytes."""
    cl = request.headers.get("content-length")
    if cl is not None:
        try:
            n = int(cl)
        except ValueError:
            raise ApiError(400, f"bad Content-Length header {cl!r}") from None
        if n > limit:
            raise ApiError(413, f"request body of {n} bytes exceeds the limit of {limit} bytes")
    chunks = []
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise ApiError(413, f"request body exceeds the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def _finite(v: Any, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ApiError(422, f"field '{field}': expected a finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class PoseIn:
    """A pose from a request: planar part, height, full orientation if given, frame, stamp."""

    pose: Pose2
    z: float
    quat: tuple[float, float, float, float] | None
    frame_id: str
    stamp: float
    matrix: npt.NDArray[np.float64] | None = None


def parse_pose_body(obj: Any, default_frame: str) -> PoseIn:
    """``{x, y, yaw[, z, frame_id]}``, a PoseStamped, or ``{head_pose: 4x4[, frame_id]}``."""
    if not isinstance(obj, dict):
        raise ApiError(422, "pose: expected a JSON object {x, y, yaw} or a PoseStamped")
    if "head_pose" in obj:
        from augmap.server.hmd import _matrix

        extra = set(obj) - {"head_pose", "frame_id", "stamp"}
        if extra:
            raise ApiError(422, f"pose: unknown fields {sorted(extra)}")
        m = _matrix(obj["head_pose"], "head_pose")
        frame = obj.get("frame_id", default_frame)
        if not isinstance(frame, str):
            raise ApiError(422, f"pose: field 'frame_id': expected a string, got {frame!r}")
        from augmap.geometry import pose3_to_pose2

        return PoseIn(
            pose3_to_pose2(m),
            float(m[2, 3]),
            None,
            frame,
            _finite(obj.get("stamp", time.time()), "stamp"),
            m,
        )
    if "pose" in obj or "header" in obj:
        try:
            ps = rosmsg.parse_pose_stamped(obj, "pose", default_frame)
        except InputError as e:
            raise ApiError(422, str(e)) from None
        return PoseIn(
            Pose2(ps.position[0], ps.position[1], ps.yaw),
            ps.position[2],
            ps.orientation,
            ps.frame_id,
            ps.stamp,
        )
    unknown = set(obj) - {"x", "y", "yaw", "z", "stamp", "frame_id"}
    if unknown:
        raise ApiError(422, f"pose: unknown fields {sorted(unknown)}")
    for k in ("x", "y", "yaw"):
        if k not in obj:
            raise ApiError(422, f"pose: missing field '{k}'")
    x, y, yaw = (_finite(obj[k], k) for k in ("x", "y", "yaw"))
    z = _finite(obj.get("z", 0.0), "z")
    frame = obj.get("frame_id", default_frame)
    if not isinstance(frame, str):
        raise ApiError(422, f"pose: field 'frame_id': expected a string, got {frame!r}")
    return PoseIn(Pose2(x, y, yaw), z, None, frame, _finite(obj.get("stamp", time.time()), "stamp"))


def apply_hmd_pose(session: Any, hmd: Any, p: PoseIn) -> dict[str, Any]:
    """Move the wearer (and sweep the virtual LiDAR when a mesh is loaded); session thread."""
    from augmap.server.hmd import head_matrix

    head = p.matrix if p.matrix is not None else head_matrix(p.pose, p.z, p.quat)
    head_map = hmd.head_in_map(head, p.frame_id if p.frame_id != session.spec.frame_id else "map")
    session.set_hmd_pose(head_map)
    out: dict[str, Any] = {"mapped": False}
    layer = hmd.sweep(head_map, session.spec)
    if layer is not None:
        session.set_hmd_layer(layer)
        out["mapped"] = True
    elif hmd.mapper is not None and not hmd.alignment.tracking:
        out["not_mapped"] = (
            f"headset alignment is {hmd.alignment.state.value}: {hmd.alignment.reason}"
        )
    out["version"] = int(session.version)
    return out


def _safe_name(name: str | None, suffixes: tuple[str, ...], field: str) -> str:
    """An upload's file name reduced to a safe base name with an allowed suffix."""
    base = Path((name or "").replace("\\", "/")).name
    suffix = Path(base).suffix.lower()
    if suffix not in suffixes:
        raise ApiError(
            415,
            f"{field}: file type {suffix or '(none)'!r} not accepted "
            f"(expected {', '.join(suffixes)})",
        )
    return "upload" + suffix


# -- the app --


def _json_request(model: type[BaseModel], required: bool = False) -> dict[str, Any]:
    """OpenAPI ``requestBody`` of a JSON body described by a pydantic model (the handlers read
    and validate the body themselves, so FastAPI would not document it)."""
    body: dict[str, Any] = {"content": {"application/json": {"schema": model.model_json_schema()}}}
    if required:
        body["required"] = True
    return {"requestBody": body}


def create_app(session: Any, config: ServerConfig | None = None) -> FastAPI:
    """The FastAPI app serving one session.

    Args:
        session: an :class:`augmap.session.Session` (the app closes it on shutdown).
        config: limits, token and rosbridge options.
    """
    cfg = config or ServerConfig()
    deltas = DeltaHub(
        max_queue=cfg.ws_queue, send_timeout=cfg.send_timeout, max_frame=cfg.max_json_bytes
    )
    bridge = RosbridgeHub(
        default_dialect=cfg.rosbridge_dialect,
        fragment_size=cfg.fragment_size,
        max_backlog=cfg.rosbridge_backlog,
        send_timeout=cfg.send_timeout,
        max_inbound=max(cfg.max_upload_bytes, cfg.max_json_bytes),
        max_topics_per_connection=cfg.rosbridge_topics_per_connection,
        max_fragment_bytes=cfg.rosbridge_fragment_bytes,
        max_queued_bytes=cfg.rosbridge_queued_bytes,
    )
    runner = SessionRunner(session, deltas, bridge)
    work = tempfile.TemporaryDirectory(prefix="augmap-serve-")
    from augmap.server.hmd import HmdBridge

    hmd = HmdBridge()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> Any:
        await runner.start()
        # the objects alive after start-up (modules, the session's arrays) never become garbage:
        # keep them out of the collector's full passes, which would stall every client at once
        gc.collect()
        gc.freeze()
        try:
            yield
        finally:
            for c in list(bridge.connections.values()):
                await c.close(1001, "server shutting down")
            await runner.stop()
            work.cleanup()

    app = FastAPI(
        title="augmap",
        version=_version(),
        lifespan=lifespan,
        description="Live collaborative map session: REST, /ws deltas, rosbridge v2.",
    )
    app.state.runner = runner
    app.state.bridge = bridge
    app.state.deltas = deltas
    app.state.config = cfg
    policy = OriginPolicy.build(cfg.allow_origins, cfg.allowed_hosts, cfg.check_host)
    if cfg.allow_origins:
        from starlette.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(cfg.allow_origins),
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type", "X-Augmap-Author"],
        )
    app.add_middleware(OriginGuard, policy=policy)  # outermost: before CORS and every route

    # -- errors --
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, e: ApiError) -> JSONResponse:
        return JSONResponse({"error": str(e)}, status_code=e.status)

    @app.exception_handler(InputError)
    async def _input_error(request: Request, e: InputError) -> JSONResponse:
        return JSONResponse({"error": str(e)}, status_code=422)

    @app.exception_handler(StateError)
    async def _state_error(request: Request, e: StateError) -> JSONResponse:
        return JSONResponse({"error": str(e)}, status_code=409)

    @app.exception_handler(NotAvailableError)
    async def _na_error(request: Request, e: NotAvailableError) -> JSONResponse:
        return JSONResponse({"error": str(e)}, status_code=501)

    @app.exception_handler(AugmapError)
    async def _aug_error(request: Request, e: AugmapError) -> JSONResponse:
        return JSONResponse({"error": str(e)}, status_code=400)

    @app.exception_handler(StorageError)
    async def _storage_error(request: Request, e: StorageError) -> JSONResponse:
        # logged once per episode by the store, not per request
        return JSONResponse({"error": str(e), "storage": e.kind}, status_code=e.status)

    async def _value_error(request: Request, e: Exception) -> JSONResponse:
        status, why = error_answer(e)
        log.info("%s %s: %s", request.method, request.url.path, why)
        return JSONResponse({"error": why}, status_code=status)

    for _exc in (RecursionError, OverflowError, ValueError, MemoryError):
        app.add_exception_handler(_exc, _value_error)

    from fastapi.exceptions import RequestValidationError

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, e: RequestValidationError) -> JSONResponse:
        errs = e.errors()
        msg = "; ".join(
            f"field '{'.'.join(str(x) for x in er['loc'])}': {er['msg']}" for er in errs[:3]
        )
        return JSONResponse({"error": msg or "invalid request"}, status_code=422)

    # -- auth --
    def authorised(token: str | None) -> bool:
        if cfg.token is None:
            return True
        return token is not None and hmac.compare_digest(token.encode(), cfg.token.encode())

    def request_token(request: Request) -> str | None:
        h = request.headers.get("authorization", "")
        if h.lower().startswith("bearer "):
            return h[7:].strip()
        return request.query_params.get("token")

    def require_write(request: Request) -> None:
        if not authorised(request_token(request)):
            raise ApiError(
                401, "this server requires a token for writes (Authorization: Bearer <token>)"
            )

    async def json_body(request: Request) -> Any:
        require_json_content(request)
        raw = await read_body(request, cfg.max_json_bytes)
        if len(raw) > 256 * 1024:  # large bodies decode off the event loop
            return await asyncio.to_thread(parse_json, raw, "request body", cfg.max_json_depth)
        return parse_json(raw, "request body", cfg.max_json_depth)

    # -- reads --
    @app.get("/healthz", tags=["meta"])
    async def healthz() -> dict[str, Any]:
        """Liveness: the session answers, with its version, whether updates can be stored
        (``storage.state``: ok, full, read-only, io, busy; memory without a database) and the
        connected clients."""
        v, storage = await runner.call(lambda: (int(session.version), session.storage_status()))
        return {
            "status": "ok",
            "version": v,
            "storage": storage,
            "ws_clients": len(deltas.clients),
            "rosbridge_clients": len(bridge.connections),
            "dropped_slow_clients": deltas.dropped_slow + bridge.dropped_slow,
            "loop_lag_max_ms": round(runner.lag_max * 1000, 1),
            "loop_stalls_over_50ms": runner.lag_stalls,
        }

    @app.get("/api/map", tags=["map"])
    async def get_map() -> dict[str, Any]:
        """Grid geometry, session version, layer names and the latest poses."""

        def info() -> dict[str, Any]:
            return {
                "version": int(session.version),
                "spec": session.spec.to_dict(),
                "layers": list(LAYERS),
                "settings": session.settings(),
                "instance": session.instance,
            }

        out = await runner.call(info)
        out["robot_pose"] = runner.robot_pose
        out["hmd_pose"] = runner.hmd_pose
        return out

    def layer_name(name: str) -> str:
        if name not in LAYERS:
            raise ApiError(404, f"no layer {name!r} (layers: {', '.join(LAYERS)})")
        return name

    @app.get("/api/layers/{name}.json", tags=["map"])
    async def get_layer_json(name: str, encoding: str = "list") -> Response:
        """A layer as JSON: int8 (-1/0..100) or, for ``costmap``, uint8 nav2 costs, row-major from
        the origin; ``encoding=base64`` sends the raw bytes."""
        name = layer_name(name)
        if encoding not in ("list", "base64"):
            raise ApiError(422, f"query 'encoding': expected list or base64, got {encoding!r}")

        def read() -> tuple[int, GridSpec, npt.NDArray[Any]]:
            return int(session.version), session.spec, runner._layer(name)

        v, spec, data = await runner.call(read)
        head = {
            "name": name,
            "version": v,
            "spec": spec.to_dict(),
            "dtype": "uint8" if data.dtype == np.uint8 else "int8",
            "encoding": encoding,
        }
        if encoding == "base64":
            body = json.dumps(
                {**head, "data": base64.b64encode(np.ascontiguousarray(data).tobytes()).decode()}
            )
        else:
            body = json.dumps(head)[:-1] + ',"data":' + rosmsg.int_list_json(data) + "}"
        return Response(body, media_type="application/json")

    @app.get(
        "/api/layers/{name}.png", tags=["map"], responses={200: {"content": {"image/png": {}}}}
    )
    async def get_layer_png(name: str, scale: int = 1) -> Response:
        """A layer as a picture (north up): occupancy grey, costmap in colour."""
        name = layer_name(name)
        if not 1 <= scale <= 8:
            raise ApiError(422, f"query 'scale': expected 1..8, got {scale}")

        def render() -> bytes:
            from augmap.grid.render import MapPicture, costmap_rgb, layer_rgb

            data = runner._layer(name)
            rgb = costmap_rgb(data) if name == "costmap" else layer_rgb(data)
            pic = MapPicture(session.spec, rgb, scale)
            out = io.BytesIO()
            pic.image.save(out, format="PNG")
            return out.getvalue()

        return Response(await runner.call(render), media_type="image/png")

    @app.get("/api/costmap", tags=["map"])
    async def get_costmap(format: str = "nav2") -> Response:
        """The costmap: ``format=nav2`` uint8 costs (0 free .. 253 inscribed, 254 lethal, 255
        unknown) or ``format=occupancy`` int8 as nav2 publishes it on ``/costmap``."""
        if format not in ("nav2", "occupancy"):
            raise ApiError(422, f"query 'format': expected nav2 or occupancy, got {format!r}")

        def read() -> tuple[int, GridSpec, npt.NDArray[Any]]:
            return int(session.version), session.spec, runner._layer("costmap")

        v, spec, cost = await runner.call(read)
        data = cost if format == "nav2" else _costmap_occ(cost)
        head = {
            "version": v,
            "spec": spec.to_dict(),
            "format": format,
            "dtype": "uint8" if format == "nav2" else "int8",
        }
        return Response(
            json.dumps(head)[:-1] + ',"data":' + rosmsg.int_list_json(data) + "}",
            media_type="application/json",
        )

    @app.get("/api/objects", tags=["map"])
    async def get_objects() -> dict[str, Any]:
        """The semantic objects as a GeoJSON FeatureCollection (map-frame metres)."""
        return await runner.call(objects_geojson, session)

    @app.get("/api/edits", tags=["edits"])
    async def get_edits() -> dict[str, Any]:
        """The edit log, oldest first (undone edits have ``active: false``)."""

        def read() -> dict[str, Any]:
            return {
                "version": int(session.version),
                "edits": list(session.edits(include_undone=True)),
            }

        return await runner.call(read)

    # -- writes --
    def check_edit_sizes(items: list[Any]) -> None:
        if len(items) > cfg.max_edits_per_request:
            raise ApiError(
                413,
                f"edits: {len(items)} edits in one request exceed the limit of "
                f"{cfg.max_edits_per_request}",
            )
        for i, e in enumerate(items):
            pts = e.get("points") if isinstance(e, dict) else None
            if isinstance(pts, list) and len(pts) > cfg.max_points_per_edit:
                raise ApiError(
                    413,
                    f"edits[{i}]: field 'points': {len(pts)} points exceed the "
                    f"limit of {cfg.max_points_per_edit}",
                )

    async def apply_edit_json(obj: Any, author: str | None, source: str) -> tuple[list[int], int]:
        from augmap.edits.ops import parse_edits

        items = obj.get("edits") if isinstance(obj, dict) else obj
        if not isinstance(items, list):
            raise ApiError(422, f'{source}: expected {{"edits": [...]}} or a list of edits')
        check_edit_sizes(items)
        if isinstance(obj, dict) and "author" in obj:
            a = obj.pop("author")
            if a is not None and not isinstance(a, str):
                raise ApiError(422, f"{source}: field 'author': expected a string, got {a!r}")
            author = a or author
        parsed = parse_edits(obj, source)
        if not parsed:
            raise ApiError(422, f"{source}: no edits")
        who = (author or cfg.author)[:200]

        def apply() -> tuple[list[int], int]:
            ids = session.apply_edits(parsed, who)
            return [int(i) for i in ids], int(session.version)

        return await runner.call(apply)

    @app.post(
        "/api/edits",
        tags=["edits"],
        openapi_extra=_json_request(EditsBody, required=True),
    )
    async def post_edits(request: Request) -> dict[str, Any]:
        """Apply edits; answers with their ids once they are durable (committed to SQLite)."""
        require_write(request)
        obj = await json_body(request)
        ids, v = await apply_edit_json(obj, request.headers.get("x-augmap-author"), "edits")
        return {"ids": ids, "version": v}

    async def undo_redo(request: Request, which: str) -> dict[str, Any]:
        require_write(request)
        raw = await read_body(request, cfg.max_json_bytes)
        author = None
        if raw.strip():
            require_json_content(request)
            body = parse_json(raw, "request body", cfg.max_json_depth)
            if not isinstance(body, dict) or set(body) - {"author"}:
                raise ApiError(422, f'{which}: body must be {{"author": <name or null>}}')
            author = body.get("author")
            if author is not None and not isinstance(author, str):
                raise ApiError(422, f"{which}: field 'author': expected a string, got {author!r}")

        rec, v = await runner.call(undo_redo_record, session, which, author)
        return {"edit": rec, "version": v}

    @app.post(
        "/api/undo",
        tags=["edits"],
        openapi_extra=_json_request(UndoBody),
    )
    async def post_undo(request: Request) -> dict[str, Any]:
        """Undo the latest active edit (of ``author`` if given); ``edit`` is null if none."""
        return await undo_redo(request, "undo")

    @app.post(
        "/api/redo",
        tags=["edits"],
        openapi_extra=_json_request(UndoBody),
    )
    async def post_redo(request: Request) -> dict[str, Any]:
        """Redo the latest undone edit (of ``author`` if given); ``edit`` is null if none."""
        return await undo_redo(request, "redo")

    @app.post(
        "/api/robot/map",
        tags=["robot"],
        openapi_extra={
            "requestBody": {
                "content": {
                    "application/json": {
                        "schema": {"type": "object", "description": "nav_msgs/OccupancyGrid"}
                    },
                    "multipart/form-data": {
                        "schema": {
                            "type": "object",
                            "properties": {
                                "yaml": {"type": "string", "format": "binary"},
                                "image": {"type": "string", "format": "binary"},
                            },
                        }
                    },
                }
            }
        },
    )
    async def post_robot_map(request: Request) -> dict[str, Any]:
        """A new robot (SLAM) map: a map_server YAML + image (multipart fields ``yaml`` and
        ``image``) or a nav_msgs/OccupancyGrid as JSON (either ROS dialect)."""
        require_write(request)
        ctype = request.headers.get("content-type", "")
        if ctype.startswith("multipart/form-data"):
            data, spec = await _map_from_upload(request, cfg, Path(work.name))
        else:
            obj = await json_body(request)
            if isinstance(obj, dict) and isinstance(obj.get("info"), dict):
                info = obj["info"]
                w, h = info.get("width"), info.get("height")
                if isinstance(w, int) and isinstance(h, int) and w * h > cfg.max_map_pixels:
                    raise ApiError(
                        413,
                        f"map: a grid of {w} x {h} cells is more than the budget of "
                        f"{cfg.max_map_pixels} (augmap serve --max-map-pixels N raises it)",
                    )
            try:
                g = await asyncio.to_thread(rosmsg.parse_occupancy_grid, obj, "map")
            except InputError as e:
                raise ApiError(422, str(e)) from None
            data, spec = g.data, g.spec
        if spec.width * spec.height == 0:
            raise ApiError(422, "map: an empty grid (0 cells)")

        def apply() -> dict[str, Any]:
            session.set_robot_map(data, spec)
            return {"version": int(session.version), "spec": session.spec.to_dict()}

        return await runner.call(apply)

    async def set_pose(request: Request, which: str) -> dict[str, Any]:
        require_write(request)
        obj = await json_body(request)
        p = parse_pose_body(obj, runner.spec.frame_id)
        if which == "hmd":
            return await runner.call(apply_hmd_pose, session, hmd, p)

        def apply() -> dict[str, Any]:
            session.set_robot_pose(p.pose)
            return {"version": int(session.version)}

        return await runner.call(apply)

    @app.post(
        "/api/robot/pose",
        tags=["robot"],
        openapi_extra={
            "requestBody": {
                "content": {
                    "application/json": {
                        "schema": {
                            "type": "object",
                            "properties": {
                                "x": {"type": "number"},
                                "y": {"type": "number"},
                                "yaw": {"type": "number"},
                            },
                        }
                    }
                }
            }
        },
    )
    async def post_robot_pose(request: Request) -> dict[str, Any]:
        """The robot's pose in the map frame ``{x, y, yaw}`` or a PoseStamped."""
        return await set_pose(request, "robot")

    @app.post(
        "/api/hmd/pose",
        tags=["hmd"],
        openapi_extra={
            "requestBody": {
                "content": {
                    "application/json": {
                        "schema": {
                            "type": "object",
                            "properties": {
                                "x": {"type": "number"},
                                "y": {"type": "number"},
                                "yaw": {"type": "number"},
                                "z": {"type": "number", "description": "head height (m)"},
                            },
                        }
                    }
                }
            }
        },
    )
    async def post_hmd_pose(request: Request) -> dict[str, Any]:
        """The headset's pose in the map frame; with a mesh uploaded, the virtual LiDAR maps
        what the wearer is looking at into the headset layer."""
        return await set_pose(request, "hmd")

    @app.post(
        "/api/hmd/mesh",
        tags=["hmd"],
        openapi_extra={
            "requestBody": {
                "content": {
                    "multipart/form-data": {
                        "schema": {
                            "type": "object",
                            "properties": {"mesh": {"type": "string", "format": "binary"}},
                        }
                    }
                }
            }
        },
    )
    async def post_hmd_mesh(request: Request) -> dict[str, Any]:
        """The headset's spatial mesh (OBJ, PLY, GLB or STL; multipart field ``mesh``, or the
        raw file with ``?name=room.obj``), size-limited; kept for the virtual LiDAR."""
        require_write(request)
        path = await _save_mesh_upload(request, cfg, Path(work.name))

        def load() -> dict[str, Any]:
            from augmap.hmd.mesh import load_mesh

            try:
                mesh = load_mesh(path)
            except (AugmapError, ValueError) as e:
                raise ApiError(422, f"mesh: {e}") from None
            finally:
                path.unlink(missing_ok=True)
            return {"mesh": hmd.set_mesh(mesh, session.spec), **hmd.status()}

        return await runner.call(load)

    @app.post(
        "/api/alignment",
        tags=["hmd"],
        openapi_extra=_json_request(AlignmentBody),
    )
    async def post_alignment(request: Request) -> dict[str, Any]:
        """A marker observation aligning the headset's frame to the map (see ``augmap.hmd``)."""
        require_write(request)
        obj = await json_body(request)
        if not isinstance(obj, dict):
            raise ApiError(422, "alignment: expected a JSON object")

        def apply() -> dict[str, Any]:
            return {**hmd.align(obj, session.robot_pose), "version": int(session.version)}

        return await runner.call(apply)

    @app.get("/api/hmd", tags=["hmd"])
    async def get_hmd() -> dict[str, Any]:
        """The headset's alignment state, mesh and number of sweeps."""
        return await runner.call(hmd.status)

    @app.post(
        "/api/plan",
        tags=["nav"],
        openapi_extra=_json_request(PlanBody, required=True),
    )
    async def post_plan(request: Request) -> dict[str, Any]:
        """An A* path on the current costmap from ``start`` (default: the robot) to ``goal``."""
        from pydantic import ValidationError

        try:
            body = PlanBody.model_validate(await json_body(request))
        except ValidationError as e:
            er = e.errors()[0]
            raise ApiError(
                422, f"plan: field '{'.'.join(str(x) for x in er['loc'])}': {er['msg']}"
            ) from None
        for name, p in (("goal", body.goal), ("start", body.start)):
            if p is not None and not all(math.isfinite(v) for v in p):
                raise ApiError(422, f"field '{name}': coordinates must be finite, got {list(p)}")
        start = body.start
        if start is None:
            rp = runner.robot_pose
            if rp is None:
                raise ApiError(409, "plan: no robot pose yet; give 'start'")
            start = (rp["x"], rp["y"])

        def run() -> dict[str, Any]:
            from augmap.nav.astar import NoPathError, plan

            spec = session.spec
            cost = runner._layer("costmap")
            try:
                path = plan(cost, spec, start, body.goal, smooth=True)
            except NoPathError as e:
                raise ApiError(409, f"plan: {e}") from None
            d = path.to_dict()
            return {
                "path": d["points"],
                "length_m": d["length_m"],
                "cost": d["cost"],
                "version": int(session.version),
            }

        out = await runner.call(run)
        deltas.broadcast({"type": "path", "version": out["version"], "points": out["path"]})
        return out

    @app.get("/api/export", tags=["map"], responses={200: {"content": {"application/zip": {}}}})
    async def get_export() -> Response:
        """A zip: nav2 maps (robot, augmented, costmap as YAML+PGM), keep-out mask + filter info,
        objects GeoJSON, EDITS.json, PNG pictures."""
        data = await runner.call(export_zip, session, runner)
        return Response(
            data,
            media_type="application/zip",
            headers={"Content-Disposition": 'attachment; filename="augmap-export.zip"'},
        )

    # -- websockets --
    @app.websocket("/ws")
    async def ws_deltas(websocket: WebSocket) -> None:
        since_raw = websocket.query_params.get("since")
        since: int | None = None
        if since_raw is not None:
            try:
                since = int(since_raw)
            except ValueError:
                await websocket.close(
                    code=1008, reason=f"since: not an integer: {since_raw[:20]!r}"
                )
                return
        can_write = authorised(websocket.query_params.get("token") or _ws_bearer(websocket))
        await deltas.serve(websocket, lambda: runner.catch_up(since), can_write)

    def ws_handler(
        which: str,
    ) -> Callable[[DeltaClient, dict[str, Any]], Awaitable[dict[str, Any]]]:
        async def handle(client: DeltaClient, msg: dict[str, Any]) -> dict[str, Any]:
            try:
                if not client.can_write:
                    raise ApiError(
                        401, f"/ws {which}: this server requires a token for writes (?token=)"
                    )
                if which == "edits":
                    extra = set(msg) - {"type", "id", "edits", "author"}
                    if extra:
                        raise ApiError(422, f"/ws edits: unknown fields {sorted(extra)}")
                    body = {"edits": msg.get("edits"), "author": msg.get("author")}
                    ids, v = await apply_edit_json(body, "ws", "/ws edits")
                    return {"type": "ack", "ids": ids, "version": v}
                if set(msg) - {"type", "id", "author"}:
                    raise ApiError(422, f'/ws {which}: expected {{"type", "id", "author"}}')
                author = msg.get("author")
                if author is not None and not isinstance(author, str):
                    raise ApiError(422, f"/ws {which}: field 'author': expected a string")
                rec, v = await runner.call(undo_redo_record, session, which, author)
                return {"type": "ack", "edit": rec, "version": v}
            except Exception as e:
                status, why = error_answer(e)
                return {"type": "error", "status": status, "error": why}

        return handle

    for _kind in ("edits", "undo", "redo"):
        deltas.handlers[_kind] = ws_handler(_kind)

    async def rosbridge_ws(websocket: WebSocket, dialect: Dialect | None) -> None:
        can_write = authorised(websocket.query_params.get("token") or _ws_bearer(websocket))
        await serve_websocket(bridge, websocket, dialect, can_write)

    @app.websocket("/rosbridge")
    async def rosbridge_default(websocket: WebSocket) -> None:
        await rosbridge_ws(websocket, None)

    @app.websocket("/rosbridge/ros1")
    async def rosbridge_ros1(websocket: WebSocket) -> None:
        await rosbridge_ws(websocket, "ros1")

    @app.websocket("/rosbridge/ros2")
    async def rosbridge_ros2(websocket: WebSocket) -> None:
        await rosbridge_ws(websocket, "ros2")

    @app.websocket("/")
    async def rosbridge_root(websocket: WebSocket) -> None:
        await rosbridge_ws(websocket, None)

    # -- web UI --
    @app.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    setup_ros_topics(bridge, runner, session, hmd, cfg, apply_edit_json)
    return app


def _ws_bearer(websocket: WebSocket) -> str | None:
    h = websocket.headers.get("authorization", "")
    return h[7:].strip() if h.lower().startswith("bearer ") else None


def _version() -> str:
    from augmap import __version__

    return __version__


def undo_redo_record(
    session: Any, which: str, author: str | None
) -> tuple[dict[str, Any] | None, int]:
    """Undo or redo on the session thread; the edit it changed (or None) and the version."""
    before = {r.id: r.active for r in session.edit_records()}
    events = getattr(session, which)(author)
    v = int(session.version)
    if not events:
        return None, v
    for r in session.edit_records():
        if before.get(r.id) != r.active:
            return dict(r.to_json()), v
    return None, v


def check_upload_length(request: Request, limit: int) -> None:
    """Multipart uploads must announce their size (the parser spools files before we see
    them): 411 without Content-Length, 413 above ``limit``."""
    cl = request.headers.get("content-length")
    if cl is None:
        raise ApiError(411, "multipart uploads need a Content-Length header")
    try:
        n = int(cl)
    except ValueError:
        raise ApiError(400, f"bad Content-Length header {cl!r}") from None
    if n > limit:
        raise ApiError(413, f"upload of {n} bytes exceeds the limit of {limit} bytes")


async def _map_from_upload(
    request: Request, cfg: ServerConfig, work: Path
) -> tuple[npt.NDArray[np.int8], GridSpec]:
    """A map_server YAML + image upload -> (data, spec); the YAML's image key is ignored (the
    uploaded image is used), so no path in the upload ever reaches the file system."""
    import yaml

    from augmap.grid.mapio import read_map

    check_upload_length(request, cfg.max_upload_bytes)
    form = await request.form(max_files=2, max_fields=4)
    y, img = form.get("yaml"), form.get("image")
    if y is None or img is None or isinstance(y, str) or isinstance(img, str):
        raise ApiError(422, "map upload: multipart fields 'yaml' and 'image' (files) are required")
    img_name = _safe_name(
        img.filename, (".pgm", ".png", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff"), "image"
    )
    ybytes = await y.read(cfg.max_json_bytes + 1)
    if len(ybytes) > cfg.max_json_bytes:
        raise ApiError(413, "map upload: the YAML file is too large")
    ibytes = await img.read(cfg.max_upload_bytes + 1)
    if len(ibytes) > cfg.max_upload_bytes:
        raise ApiError(413, f"map upload: the image exceeds {cfg.max_upload_bytes} bytes")
    try:
        doc = yaml.safe_load(ybytes.decode("utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ApiError(422, f"map.yaml: not valid YAML: {e}") from None
    if not isinstance(doc, dict):
        raise ApiError(422, "map.yaml: expected a mapping of keys (image, resolution, origin, ...)")
    check_image_pixels(ibytes, cfg.max_map_pixels, "map upload: the image")
    d = Path(tempfile.mkdtemp(dir=work))
    doc["image"] = img_name
    (d / img_name).write_bytes(ibytes)
    (d / "map.yaml").write_text(yaml.safe_dump(doc))
    try:
        # decoding takes a while for large images: off the event loop
        m = await asyncio.to_thread(read_map, d / "map.yaml")
    except InputError as e:
        raise ApiError(422, str(e).replace(str(d) + "/", "")) from None
    return m.data, m.spec


def check_image_pixels(data: bytes, budget: int, what: str) -> None:
    """413 when an image's header announces more than ``budget`` pixels (nothing is decoded).

    Headers PIL cannot read are left to the map reader, which names the problem.
    """
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            w, h = im.size
    except Image.DecompressionBombError:
        raise ApiError(413, f"{what} is far larger than {budget} pixels") from None
    except Exception:
        return
    if w * h > budget:
        raise ApiError(
            413,
            f"{what} has {w} x {h} = {w * h} pixels, more than the budget of {budget} "
            "(augmap serve --max-map-pixels N raises it)",
        )


async def _save_mesh_upload(request: Request, cfg: ServerConfig, work: Path) -> Path:
    ctype = request.headers.get("content-type", "")
    d = Path(tempfile.mkdtemp(dir=work))
    if ctype.startswith("multipart/form-data"):
        check_upload_length(request, cfg.max_upload_bytes)
        form = await request.form(max_files=1, max_fields=2)
        f = form.get("mesh")
        if f is None or isinstance(f, str):
            raise ApiError(422, "mesh upload: multipart field 'mesh' (a file) is required")
        name = _safe_name(f.filename, MESH_SUFFIXES, "mesh")
        data = await f.read(cfg.max_upload_bytes + 1)
    else:
        name = _safe_name(request.query_params.get("name"), MESH_SUFFIXES, "query 'name'")
        data = await read_body(request, cfg.max_upload_bytes)
    if len(data) > cfg.max_upload_bytes:
        raise ApiError(413, f"mesh upload exceeds the limit of {cfg.max_upload_bytes} bytes")
    if not data:
        raise ApiError(422, "mesh upload: empty file")
    p = d / name
    p.write_bytes(data)
    return p


def export_zip(session: Any, runner: SessionRunner) -> bytes:
    """Everything a nav2 user needs from the session, zipped (runs on the session thread)."""
    from augmap.grid.mapio import write_map
    from augmap.grid.render import MapPicture, costmap_rgb
    from augmap.merge.costmap import write_keepout_mask

    spec: GridSpec = session.spec
    with tempfile.TemporaryDirectory(prefix="augmap-export-") as tmp:
        d = Path(tmp)
        write_map(d / "robot_map.yaml", runner._layer("robot"), spec)
        write_map(d / "augmented_map.yaml", runner._layer("augmented"), spec)
        write_map(d / "hmd_map.yaml", runner._layer("hmd"), spec)
        cost = runner._layer("costmap")
        write_map(d / "costmap.yaml", _costmap_occ(cost), spec, mode="raw")
        write_keepout_mask(d / "keepout_mask.yaml", runner._layer("keepout"), spec)
        (d / "objects.geojson").write_text(json.dumps(objects_geojson(session), indent=1))
        edits = [dict(e) for e in session.edits(include_undone=False)]
        (d / "edits.json").write_text(json.dumps({"edits": edits}, indent=1))
        MapPicture.of_layer(spec, runner._layer("augmented")).save(d / "augmented_map.png")
        MapPicture(spec, costmap_rgb(cost)).save(d / "costmap.png")
        (d / "session.json").write_text(
            json.dumps(
                {"version": int(session.version), "spec": spec.to_dict(), "exported": time.time()},
                indent=1,
            )
        )
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(d.iterdir()):
                z.write(f, f.name)
        return buf.getvalue()


# -- rosbridge topics and services of the session --
def setup_ros_topics(
    bridge: RosbridgeHub,
    runner: SessionRunner,
    session: Any,
    hmd: Any,
    cfg: ServerConfig,
    apply_edit_json: Callable[[Any, str | None, str], Awaitable[tuple[list[int], int]]],
) -> None:
    """The topics and services augmap offers to rosbridge clients (AR apps, web apps, robots)."""
    og = rosmsg.OCCUPANCY_GRID
    for topic in ("/augmented_map", "/hmd_map", "/costmap", "/keepout_filter_mask"):
        bridge.add_topic(topic, og, latched=True, server_owned=True)
    for topic in ("/augmented_map_updates", "/costmap_updates"):
        bridge.add_topic(topic, rosmsg.OCCUPANCY_GRID_UPDATE, server_owned=True)
    bridge.add_topic("/augmap/objects", rosmsg.STRING, latched=True, server_owned=True)
    bridge.add_topic(
        "/costmap_filter_info", rosmsg.COSTMAP_FILTER_INFO, latched=True, server_owned=True
    )
    info = {
        "header": {
            "stamp": {"sec": int(time.time()), "nanosec": 0},
            "frame_id": runner.spec.frame_id,
        },
        "type": 0,
        "filter_mask_topic": "/keepout_filter_mask",
        "base": 0.0,
        "multiplier": 1.0,
    }
    bridge.publish("/costmap_filter_info", TopicMessage.from_json(info))

    async def on_map(conn: Connection, msg: Any) -> TopicMessage | None:
        g = rosmsg.parse_occupancy_grid(msg, "msg", runner.spec.frame_id)
        await runner.call(session.set_robot_map, g.data, g.spec)
        return None  # the session's change event publishes the new /map

    async def on_edits(conn: Connection, msg: Any) -> TopicMessage | None:
        text = rosmsg.parse_string(msg)
        if len(text) > cfg.max_json_bytes:
            raise InputError(f"/augmap/edits: {len(text)} bytes exceed {cfg.max_json_bytes}")
        try:
            obj = parse_json(text, "/augmap/edits data", cfg.max_json_depth)
        except ApiError as e:
            raise InputError(str(e)) from None
        if isinstance(obj, dict) and "op" in obj:
            obj = [obj]
        try:
            await apply_edit_json(obj, f"rosbridge:{conn.peer}", "/augmap/edits")
        except ApiError as e:
            raise InputError(str(e)) from None
        return TopicMessage(lambda d: rosmsg.string_msg_json(text))

    def pose_handler(which: str) -> Callable[[Connection, Any], Awaitable[TopicMessage | None]]:
        async def handler(conn: Connection, msg: Any) -> TopicMessage | None:
            ps = rosmsg.parse_pose_stamped(msg, "msg", runner.spec.frame_id)
            pose = Pose2(ps.position[0], ps.position[1], ps.yaw)
            if which == "robot":
                await runner.call(session.set_robot_pose, pose)
            else:
                p = PoseIn(pose, ps.position[2], ps.orientation, ps.frame_id, ps.stamp)
                await runner.call(apply_hmd_pose, session, hmd, p)
            return None  # the session's change event publishes the pose to every subscriber

        return handler

    bridge.add_topic("/map", og, latched=True, handler=on_map)
    bridge.add_topic("/augmap/edits", rosmsg.STRING, handler=on_edits)
    bridge.add_topic("/hmd/pose", rosmsg.POSE_STAMPED, latched=True, handler=pose_handler("hmd"))
    bridge.add_topic(
        "/robot/pose", rosmsg.POSE_STAMPED, latched=True, handler=pose_handler("robot")
    )

    def trigger(which: str) -> Callable[[Connection, Any], Awaitable[tuple[bool, Any]]]:
        async def handler(conn: Connection, args: Any) -> tuple[bool, Any]:
            if args not in (None, {}, []):
                raise InputError(
                    f"/augmap/{which}: std_srvs/Trigger takes no arguments, got {args!r}"
                )

            rec, _ = await runner.call(undo_redo_record, session, which, None)
            if rec is None:
                return True, {"success": False, "message": f"nothing to {which}"}
            return True, {"success": True, "message": f"{which}: edit {rec['id']}"}

        return handler

    bridge.add_service("/augmap/undo", rosmsg.TRIGGER, trigger("undo"))
    bridge.add_service("/augmap/redo", rosmsg.TRIGGER, trigger("redo"))
