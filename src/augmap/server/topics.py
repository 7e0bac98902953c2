"""The rosbridge topics and services of a session.

Published (latched): ``/map`` (robot layer), ``/hmd_map``, ``/augmented_map`` and ``/costmap``
(``nav_msgs/OccupancyGrid``, with ``map_msgs/OccupancyGridUpdate`` deltas on
``/augmented_map_updates`` and ``/costmap_updates``), ``/keepout_filter_mask`` with
``/costmap_filter_info`` (``nav2_msgs/CostmapFilterInfo``), ``/augmap/objects`` (GeoJSON in a
``std_msgs/String``), ``/robot/pose`` and ``/hmd/pose`` (``geometry_msgs/PoseStamped``).
Consumed: clients publish ``/map``, ``/augmap/edits`` (EDITS.json text), ``/robot/pose`` and
``/hmd/pose``, and call ``/augmap/undo`` and ``/augmap/redo`` (``std_srvs/Trigger``); the
rosapi services (``/rosapi/topics``, ...: :mod:`augmap.server.rosapi`) list all of them.
Messages are rendered lazily, once per dialect, only when someone subscribes.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.merge.costmap import costmap_to_occupancy_grid
from augmap.server import actions, rosmsg
from augmap.server.bodies import PoseIn, parse_json
from augmap.server.errors import ApiError
from augmap.server.rosapi import add_rosapi
from augmap.server.rosbridge import Connection, TopicMessage
from augmap.server.rosmsg import Dialect
from augmap.server.runner import PoseState, Snapshot
from augmap.server.state import ServerState

#: each layer's full topic and, for the two nav2 subscribes to, its update topic
LAYER_TOPICS: dict[str, tuple[str, ...]] = {
    "robot": ("/map",),
    "hmd": ("/hmd_map",),
    "augmented": ("/augmented_map", "/augmented_map_updates"),
    "costmap": ("/costmap", "/costmap_updates"),
    "keepout": ("/keepout_filter_mask",),
}


def _occ(layer: str, data: npt.NDArray[Any]) -> npt.NDArray[Any]:
    return np.asarray(costmap_to_occupancy_grid(data)) if layer == "costmap" else data


class SessionTopics:
    """Publishes a session's layers, objects and poses on the hub (the runner's publisher)."""

    def __init__(self, st: ServerState) -> None:
        self.st = st
        self.bridge = st.bridge

    def layer(self, snap: Snapshot, delta: bool) -> None:
        """Publish a layer on its rosbridge topics (whole map or OccupancyGridUpdate)."""
        topics = LAYER_TOPICS.get(snap.layer)
        if not topics:
            return
        full, layer = snap.full, snap.layer
        spec, stamp, v = snap.spec, snap.stamp, snap.version

        def render(d: Dialect) -> str:  # lazily: only when someone subscribes
            return rosmsg.occupancy_grid_json(_occ(layer, full), spec, stamp, d, seq=v)

        self.bridge.publish(topics[0], TopicMessage(render, v, size_hint=full.size * 4))
        if len(topics) < 2 or not delta or snap.part is None:
            return
        if not self.bridge.has_subscribers(topics[1]):
            return
        w, part = snap.window, _occ(layer, snap.part)
        self.bridge.publish(
            topics[1],
            TopicMessage(
                lambda d: rosmsg.occupancy_grid_update_json(
                    part, w.ix0, w.iy0, spec.frame_id, stamp, d, seq=v
                ),
                v,
                size_hint=part.size * 4,
            ),
        )

    def objects(self, version: int, geojson: str) -> None:
        """Publish the objects on ``/augmap/objects``."""
        text = rosmsg.string_msg_json(geojson)
        self.bridge.publish("/augmap/objects", TopicMessage(lambda d: text, version))

    def pose(self, version: int, p: PoseState) -> None:
        """Publish a pose on ``/robot/pose`` or ``/hmd/pose``."""
        ps = rosmsg.PoseStamped.planar(p.x, p.y, p.yaw, p.frame_id, p.stamp, p.z)
        topic = "/robot/pose" if p.which == "robot" else "/hmd/pose"
        self.bridge.publish(
            topic,
            TopicMessage(
                lambda d: rosmsg.dumps(rosmsg.encode_pose_stamped(ps, d, version)), version
            ),
        )


def setup_topics(st: ServerState) -> SessionTopics:
    """Register the session's topics and services on the hub; returns the publisher."""
    bridge, runner, cfg = st.bridge, st.runner, st.config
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
        try:
            await actions.set_robot_map(st, g.data, g.spec)
        except ApiError as e:
            raise InputError(str(e)) from None
        return None  # the session's change event publishes the new /map

    async def on_edits(conn: Connection, msg: Any) -> TopicMessage | None:
        text = rosmsg.parse_string(msg)
        if len(text) > cfg.max_json_bytes:
            raise InputError(f"/augmap/edits: {len(text)} bytes exceed {cfg.max_json_bytes}")
        try:
            obj = parse_json(text, "/augmap/edits data", cfg.max_json_depth)
            if isinstance(obj, dict) and "op" in obj:
                obj = [obj]
            await actions.apply_json(st, obj, f"rosbridge:{conn.peer}", "/augmap/edits")
        except ApiError as e:
            raise InputError(str(e)) from None
        return TopicMessage(lambda d: rosmsg.string_msg_json(text))

    def pose_handler(which: str) -> Callable[[Connection, Any], Awaitable[TopicMessage | None]]:
        async def handler(conn: Connection, msg: Any) -> TopicMessage | None:
            ps = rosmsg.parse_pose_stamped(msg, "msg", runner.spec.frame_id)
            pose = Pose2(ps.position[0], ps.position[1], ps.yaw)
            p = PoseIn(pose, ps.position[2], ps.orientation, ps.frame_id, ps.stamp)
            await actions.set_pose(st, which, p)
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
            rec, _ = await actions.undo_redo(st, which, None)
            if rec is None:
                return True, {"success": False, "message": f"nothing to {which}"}
            return True, {"success": True, "message": f"{which}: edit {rec['id']}"}

        return handler

    bridge.add_service("/augmap/undo", rosmsg.TRIGGER, trigger("undo"))
    bridge.add_service("/augmap/redo", rosmsg.TRIGGER, trigger("redo"))
    add_rosapi(bridge)
    return SessionTopics(st)
