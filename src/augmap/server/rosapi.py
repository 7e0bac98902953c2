"""rosapi over rosbridge: what tools that list topics and services ask first.

roslibpy's ``get_topics`` / ``get_topic_type`` / ``get_services`` (and roslib's, webviz-like
UIs) call the services of ROS's ``rosapi`` node. They are answered here from the hub's own
registry: the server's topics and services, and those rosbridge clients advertise. Types are
spelled in the connection's dialect (``nav_msgs/msg/OccupancyGrid`` for ROS 2,
``nav_msgs/OccupancyGrid`` for ROS 1), as rosbridge_server does. They change nothing, so they
need no token.

Offered: ``/rosapi/topics``, ``/rosapi/topic_type``, ``/rosapi/topics_for_type``,
``/rosapi/topics_and_raw_types`` (each type's full definition, as Foxglove's rosbridge source
asks for it: the message and every type it uses, from rosbags' typestore),
``/rosapi/services``, ``/rosapi/service_type``, ``/rosapi/services_for_type``,
``/rosapi/nodes``, ``/rosapi/node_details`` and ``/rosapi/get_time``.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Awaitable, Callable
from typing import Any

from augmap.errors import InputError
from augmap.server.rosbridge import Connection, RosbridgeHub
from augmap.server.rosmsg import normalise_name, normalise_type, ros2_type

#: the node name the server's topics and services belong to
NODE = "/augmap_server"

Handler = Callable[[Connection, Any], Awaitable[tuple[bool, Any]]]


def _spell(type_norm: str | None, conn: Connection, kind: str = "msg") -> str:
    if not type_norm:
        return ""
    return ros2_type(type_norm, kind) if conn.dialect == "ros2" else type_norm


@functools.lru_cache(maxsize=256)
def raw_definition(type_norm: str, dialect: str) -> str:
    """The full text definition of a message type (``gendeps --cat``: the message, then each
    type it uses after a line of ``=``), in the dialect's spelling; "" for a type not known."""
    from augmap.link.msgs import typestore

    store = typestore()
    name = ros2_type(type_norm)
    if name not in store.fielddefs:
        return ""
    if dialect == "ros2":
        return str(store.generate_msgdef(name, ros_version=2)[0])
    text = str(store.generate_msgdef(name, ros_version=1)[0])
    # ROS 1's Header carries a sequence number (the ROS 2 one rosbags converts has none)
    return text.replace(
        "MSG: std_msgs/Header\ntime stamp", "MSG: std_msgs/Header\nuint32 seq\ntime stamp"
    )


def _arg(args: Any, key: str, service: str) -> str:
    if not isinstance(args, dict) or not isinstance(args.get(key), str):
        raise InputError(f"{service}: expected arguments {{{key!r}: string}}, got {args!r}")
    return str(args[key])


def _type_arg(args: Any, service: str) -> str | None:
    """The ``type`` argument normalised (None: not a type name, so nothing has it)."""
    t = _arg(args, "type", service)
    try:
        return normalise_type(t)
    except InputError:
        return None


def add_rosapi(hub: RosbridgeHub) -> None:
    """Register the rosapi services on ``hub`` (read-only: callable without the token)."""

    def topics() -> list[tuple[str, str | None]]:
        return sorted((n, t.type) for n, t in hub.topics.items())

    def services() -> list[tuple[str, str | None]]:
        return sorted((n, s.type) for n, s in hub.services.items())

    async def get_topics(conn: Connection, args: Any) -> tuple[bool, Any]:
        ts = topics()
        return True, {"topics": [n for n, _ in ts], "types": [_spell(t, conn) for _, t in ts]}

    async def topics_and_raw_types(conn: Connection, args: Any) -> tuple[bool, Any]:
        ts = topics()
        return True, {
            "topics": [n for n, _ in ts],
            "types": [_spell(t, conn) for _, t in ts],
            "typedefs_full_text": [raw_definition(t, conn.dialect) if t else "" for _, t in ts],
        }

    async def topic_type(conn: Connection, args: Any) -> tuple[bool, Any]:
        name = normalise_name(_arg(args, "topic", "/rosapi/topic_type"))
        t = hub.topics.get(name)
        return True, {"type": _spell(t.type if t else None, conn)}

    async def topics_for_type(conn: Connection, args: Any) -> tuple[bool, Any]:
        want = _type_arg(args, "/rosapi/topics_for_type")
        return True, {"topics": [n for n, t in topics() if want is not None and t == want]}

    async def get_services(conn: Connection, args: Any) -> tuple[bool, Any]:
        return True, {"services": [n for n, _ in services()]}

    async def service_type(conn: Connection, args: Any) -> tuple[bool, Any]:
        name = normalise_name(_arg(args, "service", "/rosapi/service_type"), "service")
        s = hub.services.get(name)
        return True, {"type": _spell(s.type if s else None, conn, "srv")}

    async def services_for_type(conn: Connection, args: Any) -> tuple[bool, Any]:
        want = _type_arg(args, "/rosapi/services_for_type")
        return True, {"services": [n for n, t in services() if want is not None and t == want]}

    async def nodes(conn: Connection, args: Any) -> tuple[bool, Any]:
        return True, {"nodes": [NODE]}

    async def node_details(conn: Connection, args: Any) -> tuple[bool, Any]:
        node = _arg(args, "node", "/rosapi/node_details")
        if node != NODE:
            return True, {"subscribing": [], "publishing": [], "services": []}
        own = [(n, t) for n, t in hub.topics.items() if t.server]
        return True, {
            "publishing": sorted(n for n, t in own if t.handler is None),
            "subscribing": sorted(n for n, t in own if t.handler is not None),
            "services": sorted(n for n, s in hub.services.items() if s.handler is not None),
        }

    async def get_time(conn: Connection, args: Any) -> tuple[bool, Any]:
        t = time.time()
        sec, nsec = int(t), int((t % 1.0) * 1e9)
        # both spellings: ROS 1 tools read secs/nsecs, ROS 2 ones sec/nanosec
        return True, {"time": {"secs": sec, "nsecs": nsec, "sec": sec, "nanosec": nsec}}

    table: dict[str, tuple[str, Handler]] = {
        "topics": ("rosapi/Topics", get_topics),
        "topic_type": ("rosapi/TopicType", topic_type),
        "topics_for_type": ("rosapi/TopicsForType", topics_for_type),
        "topics_and_raw_types": ("rosapi/TopicsAndRawTypes", topics_and_raw_types),
        "services": ("rosapi/Services", get_services),
        "service_type": ("rosapi/ServiceType", service_type),
        "services_for_type": ("rosapi/ServicesForType", services_for_type),
        "nodes": ("rosapi/Nodes", nodes),
        "node_details": ("rosapi/NodeDetails", node_details),
        "get_time": ("rosapi/GetTime", get_time),
    }
    for name, (type_, handler) in table.items():
        hub.add_service(f"/rosapi/{name}", type_, handler, read_only=True)
