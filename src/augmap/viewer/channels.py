"""The augmap channels and the publisher that keeps them in step with a session.

:class:`Channels` declares every topic once in a ``foxglove.Context``; whatever sinks are bound
to that context (a live WebSocket server, an MCAP file, or both) receive the same messages.

- ``/augmap/map`` (``foxglove.Grid``): the whole map, fields :data:`~messages.GRID_FIELDS`;
- ``/augmap/map_update`` (``foxglove.Grid``): the window that changed, same fields;
- ``/augmap/scene`` (``foxglove.SceneUpdate``): objects, edits (keep-out zones), plan, people;
- ``/hmd/mesh`` (``foxglove.SceneUpdate``): the headset's spatial mesh, placed in ``map``;
- ``/tf`` (``foxglove.FrameTransforms``): map -> odom -> base_link -> laser, map -> headset;
- ``/robot/pose``, ``/hmd/pose`` (``foxglove.PoseInFrame``): the robot and headset in ``map``;
- ``/scan`` (``foxglove.LaserScan``): the live laser scan, in ``laser``;
- ``/augmap/log`` (``foxglove.Log``): events (changes, collisions, loop closures);
- ``/augmap/metrics`` (JSON): figures over time, for the plot panel;
- ``/augmap/classes`` (JSON): class id -> class name of the grid's ``class_id`` field.

:class:`SessionPublisher` subscribes to a :class:`~augmap.session.Session`, collects what changed
and publishes it on :meth:`~SessionPublisher.flush`: the changed window of the map at once, the
whole map at a bounded rate (large grids are expensive to send), the scene and poses when they
changed. The simulator and ``augmap slam`` call ``flush`` at their own (simulated) times; the live
server calls it from a thread.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np
import numpy.typing as npt
from foxglove import Channel, Context, Schema
from foxglove.channels import (
    FrameTransformsChannel,
    GridChannel,
    LaserScanChannel,
    LogChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)

from augmap.geometry import Pose2, pose2_to_pose3
from augmap.grid.spec import Window
from augmap.semantic.palette import class_colours
from augmap.viewer import messages as m

METRICS_SCHEMA = b'{"type": "object", "additionalProperties": {"type": "number"}}'
CLASSES_SCHEMA = (
    b'{"type": "object", "properties": {"classes": {"type": "object", '
    b'"additionalProperties": {"type": "string"}}}}'
)
MAP_LAYERS = frozenset({"augmented", "costmap", "keepout", "provenance", "objects", "spec"})
SCENE_LAYERS = frozenset({"edits", "objects", "spec"})


class Channels:
    """Every augmap topic, declared in one Foxglove context."""

    def __init__(self, context: Context) -> None:
        self.context = context
        self.map = GridChannel("/augmap/map", context=context)
        self.map_update = GridChannel("/augmap/map_update", context=context)
        self.scene = SceneUpdateChannel("/augmap/scene", context=context)
        self.mesh = SceneUpdateChannel("/hmd/mesh", context=context)
        self.tf = FrameTransformsChannel("/tf", context=context)
        self.robot_pose = PoseInFrameChannel("/robot/pose", context=context)
        self.hmd_pose = PoseInFrameChannel("/hmd/pose", context=context)
        self.scan = LaserScanChannel("/scan", context=context)
        self.log = LogChannel("/augmap/log", context=context)
        self.metrics = Channel(
            "/augmap/metrics",
            message_encoding="json",
            schema=Schema(name="augmap.Metrics", encoding="jsonschema", data=METRICS_SCHEMA),
            context=context,
        )
        self.classes = Channel(
            "/augmap/classes",
            message_encoding="json",
            schema=Schema(name="augmap.Classes", encoding="jsonschema", data=CLASSES_SCHEMA),
            context=context,
        )


class SessionPublisher:
    """Publishes a session's state on :class:`Channels` as it changes.

    Args:
        session: the :class:`~augmap.session.Session` to follow.
        channels: where to publish.
        clock: nanoseconds for the messages' stamps and log times (wall clock by default; the
            simulator passes its simulated time).
        full_interval: the least time (s) between two whole-map messages; changes in between go
            out at once as ``/augmap/map_update`` windows, and the next whole map follows.
        laser_offset: the laser in ``base_link`` (static TF).
        duty: the largest share of wall time whole-map messages may take (a 4000 x 4000 grid
            of five fields is 80 MB): after one that took ``c`` seconds the next waits at least
            ``c / duty``; None (recordings at a simulated clock) for no such bound.
    """

    def __init__(
        self,
        session: Any,
        channels: Channels,
        clock: Callable[[], int] = time.time_ns,
        full_interval: float = 1.0,
        laser_offset: Pose2 | None = None,
        duty: float | None = None,
    ) -> None:
        self.session = session
        self.duty = duty
        self._full_cost_s = 0.0
        self._last_full_wall = 0.0
        self.ch = channels
        self.clock = clock
        self.full_interval = float(full_interval)
        self.laser_offset = laser_offset or Pose2(0.0, 0.0, 0.0)
        self._lock = threading.Lock()
        self._dirty_map: Window | None = None
        self._full_due = True
        self._scene_due = True
        self._poses_due = True
        self._last_full_ns: int | None = None
        self._path: list[tuple[float, float]] = []
        self._people: list[m.PersonState] = []
        self._robot: Pose2 | None = None
        self._class_table: dict[str, int] = {}
        self._class_layer: npt.NDArray[np.uint8] | None = None
        self._odom: Pose2 | None = None
        self._scene_sig: dict[str, object] = {}
        self._unsubscribe: Callable[[], None] | None = None
        self.published = {"map": 0, "map_update": 0, "scene": 0, "tf": 0}

    # -- following the session -----------------------------------------------------------------
    def attach(self) -> SessionPublisher:
        """Start following the session's change events (idempotent)."""
        if self._unsubscribe is None:
            self._unsubscribe = self.session.subscribe(self._on_event)
        return self

    def detach(self) -> None:
        """Stop following the session."""
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def _on_event(self, ev: Any) -> None:
        with self._lock:
            if ev.layer in MAP_LAYERS:
                if ev.layer == "spec":
                    self._full_due = True
                    self._dirty_map = None
                elif not ev.window.empty:
                    w = ev.window
                    self._dirty_map = w if self._dirty_map is None else self._dirty_map.union(w)
                if ev.layer in {"objects", "spec"}:
                    self._class_layer = None
            if ev.layer in SCENE_LAYERS:
                self._scene_due = True
            if ev.layer in ("robot_pose", "hmd_pose"):
                self._poses_due = True

    def request_full(self) -> None:
        """Send the whole map, scene and poses at the next flush (a client just subscribed)."""
        with self._lock:
            self._full_due = self._scene_due = self._poses_due = True
            self._last_full_ns = None
            self._class_layer = None  # re-sends the class table too

    # -- extra state the session does not hold -------------------------------------------------
    def set_path(self, points: Sequence[Sequence[float]]) -> None:
        """The robot's current plan (map-frame metres); published with the scene."""
        with self._lock:
            self._path = [(float(p[0]), float(p[1])) for p in points]
            self._scene_due = True

    def set_people(self, people: Sequence[m.PersonState]) -> None:
        """Tracked people with their predicted covariance; published with the scene."""
        with self._lock:
            self._people = list(people)
            self._scene_due = True

    def set_robot(self, pose: Pose2 | None) -> None:
        """The robot's pose as the run knows it now (shown instead of the session's, which a
        simulated run updates less often); None: the session's again."""
        with self._lock:
            self._robot = pose
            self._poses_due = True

    def set_odom(self, map_to_odom: Pose2 | None) -> None:
        """map -> odom (from SLAM); without it, odom is the map frame."""
        with self._lock:
            self._odom = map_to_odom
            self._poses_due = True

    def log_scan(
        self,
        ranges: npt.ArrayLike,
        angle_min: float,
        angle_increment: float,
        max_range: float | None = None,
    ) -> None:
        """One laser scan in the ``laser`` frame, stamped now."""
        t = self.clock()
        self.ch.scan.log(
            m.laser_scan("laser", ranges, angle_min, angle_increment, t, max_range), log_time=t
        )

    def log_event(self, text: str, level: str = "info", name: str = "augmap") -> None:
        """A line for the log panel."""
        t = self.clock()
        self.ch.log.log(m.log_message(text, t, level, name), log_time=t)

    def log_metrics(self, values: dict[str, float]) -> None:
        """Figures for the plot panel (``/augmap/metrics``)."""
        t = self.clock()
        self.ch.metrics.log({k: float(v) for k, v in values.items()}, log_time=t)

    def log_mesh(
        self, vertices: npt.ArrayLike, faces: npt.ArrayLike, transform: npt.ArrayLike | None
    ) -> None:
        """The headset's spatial mesh, placed in ``map`` by ``transform`` (4 x 4, mesh -> map)."""
        t = self.clock()
        ent = m.mesh_entity(vertices, faces, transform, self.session.spec.frame_id, t)
        self.ch.mesh.log(m.scene_update([ent], t), log_time=t)

    # -- publishing ----------------------------------------------------------------------------
    def _classes(self) -> npt.NDArray[np.uint8]:
        if self._class_layer is None or self._class_layer.shape != self.session.spec.shape:
            objects = self.session.objects()
            self._class_table = m.class_table(objects)
            self._class_layer = m.class_layer(self.session.spec, objects, self._class_table)
            t = self.clock()
            self.ch.classes.log(
                {"classes": {str(v): k for k, v in self._class_table.items()}}, log_time=t
            )
        return self._class_layer

    def _grid(self, window: Window | None, t: int) -> Any:
        s = self.session
        spec = s.spec
        win = spec.full_window() if window is None else window
        return m.map_grid(
            m.window_spec(spec, win),
            s.layer("augmented", win),
            s.layer("costmap", win),
            s.layer("provenance", win),
            self._classes()[win.slices],
            s.layer("keepout", win),
            t,
        )

    def _full_allowed(self, t: int) -> bool:
        if self._last_full_ns is None:
            return True
        if t - self._last_full_ns < self.full_interval * 1e9:
            return False
        if self.duty is None:
            return True
        # a whole map costs `_full_cost_s` of this process' time: send it at most `duty` of the time
        return time.monotonic() - self._last_full_wall >= self._full_cost_s / self.duty

    def flush(self, force: bool = False) -> None:
        """Publish what changed since the last flush (``force``: the whole map and scene now)."""
        t = self.clock()
        with self._lock:
            dirty, self._dirty_map = self._dirty_map, None
            full_due = self._full_due or force
            scene_due, self._scene_due = self._scene_due or force, False
            poses_due, self._poses_due = self._poses_due or force, False
            path = list(self._path)
            people = list(self._people)
            odom = self._odom
        if dirty is not None:
            # the changed window goes out at once; a whole map follows at the bounded rate
            self.ch.map_update.log(self._grid(dirty, t), log_time=t)
            self.published["map_update"] += 1
            full_due = True
        sent_full = False
        if full_due and (force or self._full_allowed(t)):
            sent_full = True
            w0 = time.perf_counter()
            self.ch.map.log(self._grid(None, t), log_time=t)
            self._full_cost_s = time.perf_counter() - w0
            self._last_full_ns = t
            self._last_full_wall = time.monotonic()
            self.published["map"] += 1
            full_due = False
        if full_due:
            with self._lock:
                self._full_due = True
        else:
            with self._lock:
                self._full_due = False
        if scene_due or sent_full:
            self._publish_scene(t, path, people, full=sent_full)
        if poses_due:
            self._publish_poses(t, odom)

    def _publish_scene(
        self, t: int, path: list[tuple[float, float]], people: list[m.PersonState], full: bool
    ) -> None:
        """Entities that changed since the last scene message (deletions for those gone), or,
        with ``full``, every entity after deleting all (a snapshot a seeking player can use)."""
        s = self.session
        frame = s.spec.frame_id
        objects = s.objects()
        current: dict[str, tuple[object, Callable[[], Any]]] = {}
        if objects:
            rgb = {
                k: (r / 255.0, g / 255.0, b / 255.0)
                for k, (r, g, b) in class_colours(o.class_name for o in objects).items()
            }
            for o in objects:
                sig = (
                    o.class_name,
                    tuple(o.polygon),
                    getattr(o, "action", None),
                    rgb[o.class_name],
                )
                current[f"object/{o.id}"] = (
                    sig,
                    partial(m.object_entity, o, frame, t, rgb[o.class_name]),
                )
        res = s.spec.resolution
        for e in s.edits():
            current[f"edit/{e['id']}"] = (e["id"], partial(m.edit_entity, e, frame, t, res))
        if len(path) >= 2:
            current["plan/robot"] = (tuple(path), partial(m.path_entity, "robot", path, frame, t))
        for p in people:
            current[f"person/{p.id}"] = (p, partial(m.person_entity, p, frame, t))
        if full:
            entities = [make() for _, make in current.values()]
            update = m.scene_update(entities, t, replace=True)
        else:
            old = self._scene_sig
            entities = [make() for k, (sig, make) in current.items() if old.get(k) != sig]
            gone = [k for k in old if k not in current]
            if not entities and not gone:
                return
            update = m.scene_update(entities, t, replace=False, delete_ids=gone)
        self._scene_sig = {k: sig for k, (sig, _) in current.items()}
        self.ch.scene.log(update, log_time=t)
        self.published["scene"] += 1

    def _publish_poses(self, t: int, odom: Pose2 | None) -> None:
        s = self.session
        frame = s.spec.frame_id
        tfs = []
        robot = self._robot or s.robot_pose
        if robot is not None:
            map_odom = odom or Pose2(0.0, 0.0, 0.0)
            tfs.append(m.frame_transform(frame, "odom", map_odom, t))
            tfs.append(m.frame_transform("odom", "base_link", map_odom.inverse() @ robot, t))
            tfs.append(m.frame_transform("base_link", "laser", self.laser_offset, t))
            self.ch.robot_pose.log(m.pose_in_frame(frame, robot, t), log_time=t)
        head = getattr(s, "hmd_pose3", None)
        if head is None and s.hmd_pose is not None:
            head = pose2_to_pose3(s.hmd_pose, 1.6)
        if head is not None:
            tfs.append(m.frame_transform(frame, "headset", head, t))
            self.ch.hmd_pose.log(m.pose_in_frame(frame, head, t), log_time=t)
        if tfs:
            self.ch.tf.log(m.frame_transforms(tfs), log_time=t)
            self.published["tf"] += 1
