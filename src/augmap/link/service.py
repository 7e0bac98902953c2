"""The robot link service: a transport (Zenoh or a rosbridge client), the robot's inputs, online
SLAM or the robot's own map, and the session's outputs into the ROS graph.

Inputs (topic names remappable in :class:`LinkConfig`):

- ``sensor_msgs/LaserScan`` on ``scan_topic``, ``nav_msgs/Odometry`` on ``odom_topic`` and/or
  TF ``odom -> base_link`` on ``/tf``, static ``base_link -> laser`` on ``/tf_static``;
- or, with ``robot_map_topic`` (the robot runs its own SLAM), its ``nav_msgs/OccupancyGrid``
  becomes the robot layer and TF ``map -> odom -> base_link`` gives the robot pose.

With ``slam=True`` the scans drive :class:`LiveSlam`: ``/map`` (latched) and TF ``map -> odom``
are published at each render, and the session's robot layer and robot pose follow.

Outputs, from the session's change events, coalesced every ``output_period`` s: the augmented map
and the costmap as ``nav_msgs/OccupancyGrid`` (latched; a full grid at most every
``full_period`` s while they change) plus ``map_msgs/OccupancyGridUpdate`` deltas of the changed
window in between; the keep-out mask (latched) and ``nav2_msgs/CostmapFilterInfo`` (latched, type
0, base 0, multiplier 1) so nav2's keep-out filter uses it unchanged; ``/augmap/objects``
(``std_msgs/String``, GeoJSON, latched) and ``/robot/pose`` (``geometry_msgs/PoseStamped``).

The session is only touched through ``call`` (the server passes its session thread's runner).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec, Window
from augmap.link import msgs
from augmap.link.anchors import AnchorSet, SweepAnchors
from augmap.link.ingest import Frames, ScanIngest
from augmap.link.live import LiveSlam, MapUpdate
from augmap.slam.config import SlamConfig
from augmap.typing import FloatArray


class LinkPublisher(Protocol):
    def put(self, payload: bytes) -> None: ...


class Transport(Protocol):
    """What the service needs from a link: CDR in, CDR out."""

    def advertise(self, topic: str, msgtype: str, latched: bool = False) -> LinkPublisher: ...

    def subscribe(
        self,
        topic: str,
        msgtype: str,
        callback: Callable[[str, bytes], None],
        latched: bool = False,
    ) -> None: ...

    def close(self) -> None: ...


Call = Callable[..., Any]


def direct_call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    return fn(*args, **kwargs)


@dataclass(frozen=True)
class LinkConfig:
    """Topics, frames and rates of the robot link (every name remappable)."""

    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    tf_topic: str = "/tf"
    tf_static_topic: str = "/tf_static"
    robot_map_topic: str | None = None
    slam: bool = False
    frames: Frames = field(default_factory=Frames)
    map_topic: str = "/map"
    augmented_topic: str = "/augmented_map"
    costmap_topic: str = "/costmap"
    keepout_topic: str = "/keepout_filter_mask"
    filter_info_topic: str = "/costmap_filter_info"
    objects_topic: str = "/augmap/objects"
    pose_topic: str = "/robot/pose"
    status_topic: str = "/augmap/link_status"
    status_period: float = 1.0
    map_period: float = 1.0
    output_period: float = 0.2
    full_period: float = 1.0
    max_wait: float = 1.0
    slam_config: SlamConfig | None = None
    resolution: float | None = None


def objects_geojson(objects: list[Any]) -> dict[str, Any]:
    feats = []
    for o in objects:
        ring = [list(p) for p in o.polygon]
        if ring and ring[0] != ring[-1]:
            ring.append(list(ring[0]))
        feats.append(
            {
                "type": "Feature",
                "id": o.id,
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {"class": o.class_name, "action": o.action},
            }
        )
    return {"type": "FeatureCollection", "features": feats}


@dataclass
class _Grid:
    topic: str
    update_topic: str | None
    layer: str
    full_pub: LinkPublisher
    update_pub: LinkPublisher | None
    dirty: Window | None = None
    dirty_since_full: bool = True
    last_full: float = -1e9
    spec: GridSpec | None = None


class RobotLink:
    """See the module doc. ``start()``, ``stop()``, ``stats()``."""

    def __init__(
        self,
        session: Any,
        transport: Transport,
        config: LinkConfig | None = None,
        call: Call = direct_call,
    ) -> None:
        self.session = session
        self.transport = transport
        self.config = c = config or LinkConfig()
        self.call = call
        self.ingest = ScanIngest(c.frames, max_wait=c.max_wait)
        self.slam: LiveSlam | None = None
        if c.slam:
            self.slam = LiveSlam(
                self.ingest,
                self._on_map,
                c.slam_config,
                map_period=c.map_period,
                resolution=c.resolution,
                frame_id=c.frames.map,
            )
        self._lock = threading.Lock()
        self.anchors = AnchorSet()
        self._seen_edits: set[int] = set()
        #: the server's headset (``.mapper``, an :class:`augmap.hmd.sensor.HmdMapper`): its
        #: sweeps ride the pose graph as the edits do (set before ``start``; None: no headset)
        self.hmd: Any = None
        self.sweeps = SweepAnchors()
        if self.slam is not None:
            self.slam.on_render.append(self._place_anchored)
        self._grids: list[_Grid] = []
        self._objects_dirty = True
        self._pose_dirty = False
        self._spec_dirty = True
        self._map_to_odom: Pose2 | None = None
        self._map_to_odom_stamp = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._unsubscribe: Callable[[], None] | None = None
        self.counts: dict[str, int] = {
            "full_grids": 0,
            "updates": 0,
            "robot_maps_in": 0,
            "robot_map_errors": 0,
            "poses": 0,
            "maps_out": 0,
        }
        self.errors: list[str] = []
        #: called with each scan received (link thread), e.g. to show it in Foxglove
        self.scan_listeners: list[Callable[[msgs.Scan], None]] = []

    # -- set-up --
    def start(self) -> None:
        c, t = self.config, self.transport
        self._pubs: dict[str, LinkPublisher] = {}
        for layer, topic, upd in (
            ("augmented", c.augmented_topic, c.augmented_topic + "_updates"),
            ("costmap", c.costmap_topic, c.costmap_topic + "_updates"),
            ("keepout", c.keepout_topic, None),
        ):
            full = t.advertise(topic, msgs.OCCUPANCY_GRID, latched=True)
            up = t.advertise(upd, msgs.OCCUPANCY_GRID_UPDATE) if upd else None
            self._grids.append(_Grid(topic, upd, layer, full, up))
        self._pubs["info"] = t.advertise(c.filter_info_topic, msgs.COSTMAP_FILTER_INFO, True)
        self._pubs["objects"] = t.advertise(c.objects_topic, msgs.STRING, latched=True)
        self._pubs["pose"] = t.advertise(c.pose_topic, msgs.POSE_STAMPED)
        self._pubs["status"] = t.advertise(c.status_topic, msgs.STRING, latched=True)
        self._last_status = 0.0
        ing = self.ingest
        if c.slam or c.robot_map_topic:
            t.subscribe(c.odom_topic, msgs.ODOMETRY, lambda tp, d: ing.add_odometry_cdr(d, tp))
            t.subscribe(c.tf_topic, msgs.TF_MESSAGE, lambda tp, d: ing.add_tf_cdr(d, tp))
            t.subscribe(
                c.tf_static_topic,
                msgs.TF_MESSAGE,
                lambda tp, d: ing.add_tf_cdr(d, tp, static=True),
                latched=True,
            )
        if c.slam:
            self._pubs["map"] = t.advertise(c.map_topic, msgs.OCCUPANCY_GRID, latched=True)
            self._pubs["tf"] = t.advertise(c.tf_topic, msgs.TF_MESSAGE)
            t.subscribe(c.scan_topic, msgs.LASER_SCAN, self._on_scan)
        elif c.robot_map_topic:  # the robot maps itself: scans only for the viewers
            t.subscribe(c.scan_topic, msgs.LASER_SCAN, self._on_scan)
        if c.robot_map_topic:
            t.subscribe(c.robot_map_topic, msgs.OCCUPANCY_GRID, self._on_robot_map, latched=True)
        self._unsubscribe = self.call(self.session.subscribe, self._on_event)
        if self.slam is not None:
            self.slam.start()
        self._thread = threading.Thread(target=self._run, name="augmap-link", daemon=True)
        self._thread.start()

    def stop(self, drain: float = 10.0) -> None:
        """Stop; scans still buffered are released and mapped first (up to ``drain`` s)."""
        self.ingest.flush()
        if self.slam is not None and drain > 0:
            self.slam.wait_idle(drain)
        self._stop.set()
        if self.slam is not None:
            self.slam.stop()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._unsubscribe is not None:
            with contextlib.suppress(Exception):
                self.call(self._unsubscribe)
        self.transport.close()

    def _error(self, text: str) -> None:
        self.errors.append(text)
        del self.errors[:-20]

    # -- inputs --
    def _on_scan(self, topic: str, data: bytes) -> None:
        if self.slam is not None:
            scan = self.ingest.add_scan_cdr(data, topic)
        else:
            try:
                scan = msgs.parse_scan(data, topic)
            except InputError as e:
                self._error(str(e))
                return
        if scan is None:
            return
        for fn in list(self.scan_listeners):
            try:
                fn(scan)
            except Exception as e:  # a viewer's failure never stops the link
                self._error(f"scan listener: {e}")

    def _on_robot_map(self, topic: str, data: bytes) -> None:
        try:
            spec, arr, _ = msgs.parse_occupancy_grid(data, topic)
            self.call(self.session.set_robot_map, arr, spec)
            self.counts["robot_maps_in"] += 1
        except Exception as e:
            self.counts["robot_map_errors"] += 1
            self._error(str(e))

    def _on_map(self, u: MapUpdate) -> None:
        """A render of the live SLAM (SLAM thread): session first, then the ROS graph."""
        c = self.config
        self.call(self.session.set_robot_map, u.data, u.spec)
        self.call(self.session.set_robot_pose, u.robot_pose)
        self._pubs["map"].put(msgs.occupancy_grid(u.data, u.spec, u.stamp))
        self.counts["maps_out"] += 1
        if u.map_to_odom is not None:
            with self._lock:
                self._map_to_odom, self._map_to_odom_stamp = u.map_to_odom, u.stamp
            self._pubs["tf"].put(
                msgs.tf_message([(c.frames.map, c.frames.odom, u.map_to_odom, u.stamp)])
            )

    # -- edits riding the pose graph (with --slam) --
    def _anchor_new_edits(self) -> None:
        """Anchor edits accepted since the last look to the nodes that saw where they lie."""
        assert self.slam is not None
        recs = self.call(self.session.edit_records)
        new = [r for r in recs if r.id not in self._seen_edits and r.active]
        if not new:
            return
        with self.slam.lock:
            for r in new:
                self._seen_edits.add(r.id)
                try:
                    self.anchors.anchor(r.id, r.edit, self.slam.mapper)
                except TypeError:  # an edit kind without geometry: stays where it is
                    self.anchors.pinned.add(r.id)

    def _anchor_new_sweeps(self) -> None:
        """Anchor the headset sweeps recorded since the last look (see SweepAnchors)."""
        assert self.slam is not None
        new = self.call(self.sweeps.new_sweeps, getattr(self.hmd, "mapper", None))
        if new:
            with self.slam.lock:
                self.sweeps.anchor(new, self.slam.mapper)

    def _correct_sweeps(self, corrections: dict[int, FloatArray]) -> None:
        """(session thread) Re-place moved sweeps and give the session the rebuilt layer."""
        mapper = self.hmd.mapper
        if not mapper.correct(corrections).empty:
            self.session.set_hmd_layer(mapper.layer_int8())

    def _place_anchored(self, slam: LiveSlam) -> None:
        """After a render (SLAM thread): move anchored edits and headset sweeps with their
        optimised nodes."""
        with slam.lock:
            moved = self.anchors.moved(slam.mapper)
            swept = self.sweeps.moved(slam.mapper) if self.hmd is not None else {}
        if moved:
            self.call(self.session.place_edits, moved)
            self.counts["edits_moved"] = self.counts.get("edits_moved", 0) + len(moved)
        if swept:
            self.call(self._correct_sweeps, swept)
            self.counts["hmd_sweeps_moved"] = self.counts.get("hmd_sweeps_moved", 0) + len(swept)

    def _robot_pose_from_tf(self) -> None:
        """Robot's own SLAM: map -> base_link from TF at the newest common stamp."""
        f = self.config.frames
        tf = self.ingest.tf
        with self.ingest._lock:
            t = tf.latest_common(f.map, f.base)
            if t is None:
                return
            st, pose = tf.lookup(f.map, f.base, t)
        if st == "ok" and pose is not None:
            self.call(self.session.set_robot_pose, pose)

    # -- session events (session thread: keep it short) --
    def _on_event(self, ev: Any) -> None:
        layer = str(ev.layer)
        with self._lock:
            if layer == "spec":
                self._spec_dirty = True
                return
            if layer == "objects":
                self._objects_dirty = True
            if layer == "robot_pose":
                self._pose_dirty = True
            for g in self._grids:
                if g.layer == layer and not ev.window.empty:
                    g.dirty = ev.window.union(g.dirty)
                    g.dirty_since_full = True

    # -- output loop --
    def _run(self) -> None:
        while not self._stop.wait(self.config.output_period):
            try:
                self.ingest.poll()
                if self.config.robot_map_topic and not self.config.slam:
                    self._robot_pose_from_tf()
                if self.slam is not None:
                    self._anchor_new_edits()
                    if self.hmd is not None:
                        self._anchor_new_sweeps()
                self.flush()
            except Exception as e:  # never let a publish error end the link
                self._error(f"output: {e}")

    def _layer(self, name: str, window: Window | None = None) -> npt.NDArray[Any]:
        a = np.asarray(self.call(self.session.layer, name, window))
        if name == "costmap":
            from augmap.merge.costmap import costmap_to_occupancy_grid

            return costmap_to_occupancy_grid(a)
        return a.astype(np.int8, copy=False)

    def flush(self) -> None:
        """Publish everything that changed since the last flush (the output loop calls it)."""
        now = time.time()
        with self._lock:
            spec_dirty, self._spec_dirty = self._spec_dirty, False
            objects_dirty, self._objects_dirty = self._objects_dirty, False
            pose_dirty, self._pose_dirty = self._pose_dirty, False
            work = []
            for g in self._grids:
                work.append((g, g.dirty, g.dirty_since_full))
                g.dirty = None
        spec: GridSpec = self.call(lambda: self.session.spec)
        if spec_dirty:
            self._pubs["info"].put(
                msgs.costmap_filter_info(self.config.keepout_topic, spec.frame_id, now)
            )
        for g, dirty, since_full in work:
            full_due = (
                spec_dirty
                or g.spec != spec
                or (since_full and now - g.last_full >= self.config.full_period)
            )
            if full_due:
                g.full_pub.put(msgs.occupancy_grid(self._layer(g.layer), spec, now))
                g.spec, g.last_full, g.dirty_since_full = spec, now, False
                self.counts["full_grids"] += 1
            elif dirty is not None and not dirty.empty and g.update_pub is not None:
                part = self._layer(g.layer, dirty)
                g.update_pub.put(
                    msgs.occupancy_grid_update(part, dirty.ix0, dirty.iy0, spec.frame_id, now)
                )
                self.counts["updates"] += 1
            elif dirty is not None and not dirty.empty:
                with self._lock:  # no update topic: the next full grid carries it
                    g.dirty_since_full = True
        if objects_dirty:
            objs = self.call(self.session.objects)
            text = json.dumps(objects_geojson(objs), separators=(",", ":"))
            self._pubs["objects"].put(msgs.string(text))
        if pose_dirty:
            pose = self.call(lambda: self.session.robot_pose)
            if pose is not None:
                self._pubs["pose"].put(msgs.pose_stamped(pose, spec.frame_id, now))
                self.counts["poses"] += 1
        if now - self._last_status >= self.config.status_period:
            self._last_status = now
            self._pubs["status"].put(msgs.string(json.dumps(self.status())))
        if self.slam is not None and "tf" in self._pubs:
            with self._lock:
                m2o = self._map_to_odom
            if m2o is not None:  # keep map -> odom fresh for TF listeners between renders
                f = self.config.frames
                self._pubs["tf"].put(msgs.tf_message([(f.map, f.odom, m2o, now)]))

    def status(self) -> dict[str, Any]:
        """The small live summary published on ``status_topic`` (JSON)."""
        ing = self.ingest.counts
        out: dict[str, Any] = {
            "scans_received": ing["received"],
            "scans_released": ing["released"] + ing["no_odometry"] + ing["tf_gap"],
            "scans_dropped": ing["late"] + ing["duplicate"] + ing["malformed"],
            "pending": self.ingest.pending,
        }
        if self.slam is not None:
            out.update(
                {
                    "scans_mapped": self.slam.processed,
                    "renders": self.slam.renders,
                    "loop_closures": self.slam.mapper.loop_closures,
                }
            )
        return out

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "ingest": self.ingest.stats(),
            "outputs": dict(self.counts),
            "errors": self.errors[-5:],
        }
        if self.slam is not None:
            out["slam"] = self.slam.stats()
        stats = getattr(self.transport, "stats", None)
        if stats is not None:
            out["transport"] = {
                "published": dict(stats.published),
                "received": dict(stats.received),
                "bytes_out": stats.bytes_out,
                "bytes_in": stats.bytes_in,
                "callback_errors": stats.callback_errors,
                **{
                    k: getattr(stats, k)
                    for k in ("connects", "drops", "overflow", "resent", "bad_frames")
                    if hasattr(stats, k)
                },
            }
        return out
