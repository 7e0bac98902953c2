"""The rosbridge protocol state machine, driven frame by frame over an in-memory transport.

End-to-end behaviour with real clients (roslib under node, roslibpy, raw websockets) is in
test_rosbridge_live.py; these tests pin the protocol rules one at a time.
"""

from __future__ import annotations

import asyncio
import base64
import io
import json
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np
import pytest
from PIL import Image

from augmap.server.rosbridge import (
    Connection,
    RosbridgeHub,
    TopicMessage,
    fragment_frames,
    png_frame,
)
from augmap.server.rosmsg import dumps


class Wire:
    """What a client receives."""

    def __init__(self, delay: float = 0.0) -> None:
        self.frames: list[str] = []
        self.closed: tuple[int, str] | None = None
        self.delay = delay

    async def send(self, text: str) -> None:
        if self.delay:
            await asyncio.sleep(self.delay)
        self.frames.append(text)

    async def close(self, code: int, reason: str) -> None:
        self.closed = (code, reason)

    def ops(self) -> list[dict[str, Any]]:
        return [json.loads(f) for f in self.frames]


def connect(
    hub: RosbridgeHub,
    dialect: str = "ros2",
    forced: bool = False,
    can_write: bool = True,
    delay: float = 0.0,
) -> tuple[Connection, Wire]:
    w = Wire(delay)
    c = Connection(
        hub,
        w.send,
        w.close,
        dialect,
        can_write=can_write,  # type: ignore[arg-type]
        dialect_forced=forced,
    )
    hub.connect(c)
    return c, w


def run(coro: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(coro())


async def settle(t: float = 0.02) -> None:
    await asyncio.sleep(t)


def string_msg(s: str) -> TopicMessage:
    return TopicMessage(lambda d: dumps({"data": s}))


def test_latched_topic_sends_last_message_on_every_subscribe_only_to_that_connection() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        hub.add_topic("/map", "nav_msgs/OccupancyGrid", latched=True, server_owned=True)
        hub.publish("/map", string_msg("v1"))
        a, wa = connect(hub)
        await hub.receive(
            a,
            dumps(
                {
                    "op": "subscribe",
                    "id": "s1",
                    "topic": "map",
                    "type": "nav_msgs/msg/OccupancyGrid",
                }
            ),
        )
        await settle()
        assert [o["topic"] for o in wa.ops()] == ["map"]  # echoed exactly as spelled
        assert "id" not in wa.ops()[0]
        b, wb = connect(hub)
        await hub.receive(b, dumps({"op": "subscribe", "topic": "/map"}))
        await settle()
        assert len(wb.frames) == 1 and len(wa.frames) == 1
        # a second subscription id on the same connection gets the cache again
        await hub.receive(a, dumps({"op": "subscribe", "id": "s2", "topic": "/map"}))
        await settle()
        assert len(wa.frames) == 2
        # a live message reaches each connection once, whatever its number of subscriptions
        hub.publish("/map", string_msg("v2"))
        await settle()
        assert len(wa.frames) == 3 and len(wb.frames) == 2
        assert wa.ops()[-1]["msg"] == {"data": "v2"}
        # unsubscribing one id keeps the other; without an id, all go
        await hub.receive(a, dumps({"op": "unsubscribe", "id": "s1", "topic": "/map"}))
        hub.publish("/map", string_msg("v3"))
        await settle()
        assert len(wa.frames) == 4
        await hub.receive(a, dumps({"op": "unsubscribe", "topic": "/map"}))
        hub.publish("/map", string_msg("v4"))
        await settle()
        assert len(wa.frames) == 4 and len(wb.frames) == 4

    run(body)


def test_bad_frames_are_dropped_and_status_only_after_set_level() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        a, wa = connect(hub)
        for bad in (
            "{not json",
            "[1,2]",
            dumps({"op": "frobnicate"}),
            dumps({"op": "subscribe"}),
            dumps({"op": "subscribe", "topic": "/x", "throttle_rate": 1.5}),
            dumps({"op": "publish", "topic": "/nobody", "msg": {}}),
            b"\xff\xfe",
        ):
            await hub.receive(a, bad)
        await settle()
        assert wa.frames == [] and wa.closed is None
        await hub.receive(a, dumps({"op": "set_level", "level": "error", "id": 1}))
        await hub.receive(a, dumps({"op": "frobnicate", "id": "z"}))
        await settle()
        (st,) = wa.ops()
        assert st["op"] == "status" and st["level"] == "error" and st["id"] == "z"
        assert "frobnicate" in st["msg"]

    run(body)


def test_binary_frames_are_accepted_and_output_is_ascii_text() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        a, wa = connect(hub)
        b, _ = connect(hub)
        # ROS# sends ASCII JSON in binary frames and "id": null on advertise_service
        await hub.receive(
            a,
            dumps(
                {
                    "op": "subscribe",
                    "id": "/chat:1",
                    "topic": "/chat",
                    "type": "std_msgs/String",
                    "throttle_rate": 0,
                    "queue_length": 1,
                    "fragment_size": 2147483647,
                    "compression": "none",
                }
            ).encode(),
        )
        await hub.receive(
            b,
            json.dumps(
                {"op": "advertise", "id": "/chat", "topic": "/chat", "type": "std_msgs/String"}
            ).encode(),
        )
        await hub.receive(
            b,
            json.dumps(
                {"op": "publish", "id": "/chat", "topic": "/chat", "msg": {"data": "Grüße"}},
                ensure_ascii=False,
            ).encode(),
        )
        await settle()
        (f,) = wa.frames
        assert f.isascii() and "\\u00fc" in f
        assert json.loads(f)["msg"]["data"] == "Grüße"

    run(body)


def test_services_server_and_client_advertised() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        calls: list[Any] = []

        async def trigger(conn: Connection, args: Any) -> tuple[bool, Any]:
            calls.append(args)
            return True, {"success": True, "message": "done"}

        hub.add_service("/augmap/undo", "std_srvs/Trigger", trigger)
        a, wa = connect(hub)
        await hub.receive(
            a,
            dumps(
                {
                    "op": "call_service",
                    "id": "call_service:/augmap/undo:1",
                    "service": "/augmap/undo",
                    "args": {},
                }
            ),
        )
        await hub.receive(a, dumps({"op": "call_service", "service": "/augmap/undo#77"}))
        await hub.receive(a, dumps({"op": "call_service", "id": 5, "service": "/nope"}))
        await settle()
        r1, r2, r3 = wa.ops()
        assert r1 == {
            "op": "service_response",
            "service": "/augmap/undo",
            "id": "call_service:/augmap/undo:1",
            "values": {"success": True, "message": "done"},
            "result": True,
        }
        assert r2["id"] == "77" and r2["service"] == "/augmap/undo#77" and r2["result"] is True
        assert r3["id"] == 5 and r3["result"] is False and isinstance(r3["values"], str)
        assert calls == [{}, None]

        # a client provides a service, another calls it, the answer routes back
        p, wp = connect(hub)
        await hub.receive(
            p,
            dumps(
                {
                    "op": "advertise_service",
                    "id": None,
                    "service": "/client_svc",
                    "type": "std_srvs/srv/Trigger",
                }
            ),
        )
        c, wc = connect(hub)
        await hub.receive(
            c, dumps({"op": "call_service", "id": "q1", "service": "client_svc", "args": {}})
        )
        await settle()
        (fwd,) = wp.ops()
        assert fwd["op"] == "call_service" and fwd["service"] == "/client_svc"
        assert fwd["id"].startswith("service_request:/client_svc:")
        await hub.receive(
            p,
            dumps(
                {
                    "op": "service_response",
                    "service": "/client_svc",
                    "id": fwd["id"],
                    "values": {"success": True, "message": "hi"},
                    "result": True,
                }
            ),
        )
        await settle()
        assert wc.ops() == [
            {
                "op": "service_response",
                "service": "client_svc",
                "id": "q1",
                "values": {"success": True, "message": "hi"},
                "result": True,
            }
        ]
        # pending call fails when the provider leaves
        await hub.receive(c, dumps({"op": "call_service", "id": "q2", "service": "/client_svc"}))
        await settle()
        await hub.disconnect(p)
        await settle()
        last = wc.ops()[-1]
        assert last["id"] == "q2" and last["result"] is False and "disconnected" in last["values"]
        await hub.receive(c, dumps({"op": "call_service", "id": "q3", "service": "/client_svc"}))
        await settle()
        assert wc.ops()[-1]["result"] is False

    run(body)


def test_call_timeout_fails_the_call() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        p, _ = connect(hub)
        await hub.receive(
            p, dumps({"op": "advertise_service", "service": "/slow", "type": "std_srvs/Trigger"})
        )
        c, wc = connect(hub)
        await hub.receive(
            c, dumps({"op": "call_service", "id": "t", "service": "/slow", "timeout": 0.05})
        )
        await settle(0.15)
        (r,) = wc.ops()
        assert r["result"] is False and "timed out" in r["values"]

    run(body)


def test_writes_refused_without_token() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        got: list[Any] = []

        async def handler(conn: Connection, msg: Any) -> TopicMessage | None:
            got.append(msg)
            return None

        hub.add_topic("/augmap/edits", "std_msgs/String", handler=handler)
        hub.add_service(
            "/augmap/undo", "std_srvs/Trigger", lambda conn, args: asyncio.sleep(0, (True, {}))
        )  # type: ignore[arg-type]
        r, wr = connect(hub, can_write=False)
        await hub.receive(
            r, dumps({"op": "publish", "topic": "/augmap/edits", "msg": {"data": "x"}})
        )
        await hub.receive(r, dumps({"op": "call_service", "id": "u", "service": "/augmap/undo"}))
        await settle()
        assert got == []
        (resp,) = wr.ops()
        assert resp["result"] is False and "token" in resp["values"]

    run(body)


def test_throttle_rate_and_queue_length() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        hub.add_topic("/chat", "std_msgs/String")
        a, wa = connect(hub)
        await hub.receive(
            a, dumps({"op": "subscribe", "topic": "/chat", "throttle_rate": 100, "queue_length": 0})
        )
        for i in range(30):  # 20 ms apart for 0.6 s -> about 6 messages
            hub.publish("/chat", string_msg(str(i)))
            await asyncio.sleep(0.02)
        await settle(0.15)
        assert 4 <= len(wa.frames) <= 8
        # queue_length 1 + throttle: latest wins, the backlog never grows
        b, wb = connect(hub)
        await hub.receive(
            b, dumps({"op": "subscribe", "topic": "/chat", "throttle_rate": 200, "queue_length": 1})
        )
        for i in range(10):  # 10 ms apart: the first goes out, the rest wait for the gap
            hub.publish("/chat", string_msg(str(i)))
            await asyncio.sleep(0.01)
        await settle(0.3)
        assert [o["msg"]["data"] for o in wb.ops()] == ["0", "9"]

    run(body)


def test_slow_client_is_dropped_and_others_unaffected() -> None:
    async def body() -> None:
        hub = RosbridgeHub(max_backlog=20, send_timeout=0.2)
        hub.add_topic("/chat", "std_msgs/String")
        slow, ws = connect(hub, delay=1.0)
        fast, wf = connect(hub)
        for c in (slow, fast):
            await hub.receive(c, dumps({"op": "subscribe", "topic": "/chat"}))
        for i in range(50):
            hub.publish("/chat", string_msg(str(i)))
            await asyncio.sleep(0.002)
        await settle(0.3)
        assert ws.closed is not None and ws.closed[0] == 1008
        assert len(wf.frames) == 50
        assert hub.dropped_slow >= 1

    run(body)


def test_png_compression_and_fragments_decode_to_the_message() -> None:
    text = dumps({"op": "publish", "topic": "/map", "msg": {"data": list(range(-100, 100)) * 7}})
    frame = json.loads(png_frame(text))
    assert set(frame) == {"op", "data"} and frame["op"] == "png"
    img = Image.open(io.BytesIO(base64.b64decode(frame["data"])))
    assert img.mode == "RGB"
    raw = np.asarray(img).tobytes().decode("utf-8").rstrip("\n")
    assert raw == text
    parts = [json.loads(f) for f in fragment_frames(text, 100, "f:1")]
    assert all(p["id"] == "f:1" and p["total"] == len(parts) for p in parts)
    assert "".join(p["data"] for p in sorted(parts, key=lambda p: p["num"])) == text

    async def body() -> None:
        hub = RosbridgeHub()
        hub.add_topic("/chat", "std_msgs/String")
        a, wa = connect(hub)
        # roslib can not send fragment_size, roslibpy and ROS# do: the latest one applies
        await hub.receive(a, dumps({"op": "subscribe", "topic": "/chat", "fragment_size": 40}))
        b, wb = connect(hub)
        await hub.receive(b, dumps({"op": "subscribe", "topic": "/chat", "compression": "png"}))
        hub.publish("/chat", string_msg("x" * 100))
        await settle()
        ops = wa.ops()
        assert len(ops) > 1 and all(o["op"] == "fragment" for o in ops)
        assert json.loads("".join(o["data"] for o in ops))["msg"]["data"] == "x" * 100
        assert [o["op"] for o in wb.ops()] == ["png"]
        # inbound fragments are reassembled
        c, _ = connect(hub)
        pub = dumps({"op": "publish", "topic": "/chat", "msg": {"data": "joined"}})
        for f in reversed(fragment_frames(pub, 10, "in1")):
            await hub.receive(c, f)
        await settle()
        assert (
            json.loads("".join(o["data"] for o in wa.ops()[len(ops) :]))["msg"]["data"] == "joined"
        )

    run(body)


def test_dialect_per_subscription_and_forced_endpoint() -> None:
    async def body() -> None:
        hub = RosbridgeHub(default_dialect="ros2")
        hub.add_topic("/pose", "geometry_msgs/PoseStamped")
        a, wa = connect(hub, "ros2")
        await hub.receive(
            a, dumps({"op": "subscribe", "topic": "/pose", "type": "geometry_msgs/PoseStamped"})
        )
        r1, w1 = connect(hub, "ros1", forced=True)
        await hub.receive(
            r1,
            dumps({"op": "subscribe", "topic": "/pose", "type": "geometry_msgs/msg/PoseStamped"}),
        )
        await hub.receive(a, dumps({"op": "publish", "topic": "/pose", "msg": {"pose": {}}}))
        await settle()
        h2 = wa.ops()[0]["msg"]["header"]
        h1 = w1.ops()[0]["msg"]["header"]
        assert set(h2["stamp"]) == {"sec", "nanosec"} and "seq" not in h2  # header filled
        assert set(h1["stamp"]) == {"secs", "nsecs"} and "seq" in h1
        assert h2["stamp"]["sec"] == h1["stamp"]["secs"] > 1_600_000_000

    run(body)


def test_type_mismatch_and_server_owned_topics_are_refused() -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        hub.add_topic("/costmap", "nav_msgs/OccupancyGrid", latched=True, server_owned=True)
        a, wa = connect(hub)
        await hub.receive(a, dumps({"op": "set_level", "level": "warning"}))
        await hub.receive(
            a, dumps({"op": "subscribe", "topic": "/costmap", "type": "std_msgs/String"})
        )
        await hub.receive(a, dumps({"op": "publish", "topic": "/costmap", "msg": {}}))
        await settle()
        msgs = [o["msg"] for o in wa.ops()]
        assert len(msgs) == 2 and "type" in msgs[0] and "server publishes" in msgs[1]
        assert "/costmap" not in a.groups

    run(body)


@pytest.mark.parametrize(
    "frame",
    [
        {"op": "subscribe", "topic": "/x", "compression": "zip"},
        {"op": "subscribe", "topic": "/x", "queue_length": -1},
        {"op": "subscribe", "topic": 5},
        {"op": "advertise", "topic": "/x"},
        {"op": "call_service"},
        {"op": "service_response", "service": "/x", "id": "nope", "result": True},
        {"op": "set_level", "level": "loud"},
        {"op": "fragment", "id": "f", "data": "x", "num": 3, "total": 2},
    ],
)
def test_each_malformed_op_is_reported(frame: dict[str, Any]) -> None:
    async def body() -> None:
        hub = RosbridgeHub()
        a, wa = connect(hub)
        await hub.receive(a, dumps({"op": "set_level", "level": "info"}))
        await hub.receive(a, dumps(frame))
        await settle()
        (st,) = wa.ops()
        assert st["op"] == "status" and st["level"] == "error" and frame["op"] in st["msg"]
        assert wa.closed is None

    run(body)


# -- per-connection limits ---------------------------------------------------------------------
def test_fragment_bytes_are_bounded_per_connection_and_freed_on_close() -> None:
    async def body() -> None:
        hub = RosbridgeHub(max_fragment_bytes=10_000)
        c, w = connect(hub)
        await hub.receive(c, dumps({"op": "set_level", "level": "error"}))
        for k in range(12):  # 12 unfinished messages of 1000 bytes each: 12 000 > 10 000
            frag = {"op": "fragment", "id": f"m{k}", "data": "x" * 1000, "num": 0, "total": 2}
            await hub.receive(c, dumps(frag))
        errors = [o for o in w.ops() if o["op"] == "status"]
        assert errors and "exceed 10000 bytes" in errors[-1]["msg"]
        assert c.fragment_bytes <= 10_000
        assert not c.closed
        await hub.disconnect(c)
        assert c.fragment_bytes == 0 and not c._inbound_fragments

    run(body)


def test_topics_created_by_a_connection_are_bounded_and_forgotten() -> None:
    async def body() -> None:
        hub = RosbridgeHub(max_topics_per_connection=5)
        hub.add_topic("/map", "nav_msgs/OccupancyGrid", latched=True, server_owned=True)
        base = set(hub.topics)
        c, w = connect(hub, can_write=False)
        await hub.receive(c, dumps({"op": "set_level", "level": "error"}))
        for k in range(8):
            await hub.receive(c, dumps({"op": "subscribe", "topic": f"/t{k}"}))
        await hub.receive(c, dumps({"op": "subscribe", "topic": "/map"}))  # exists: no count
        assert len(set(hub.topics) - base) == 5
        msgs = [o["msg"] for o in w.ops() if o["op"] == "status"]
        assert len(msgs) == 3 and all("created 5 topics" in m for m in msgs)
        # a connection without the token cannot advertise (create typed topics) at all
        await hub.receive(c, dumps({"op": "advertise", "topic": "/x", "type": "std_msgs/String"}))
        assert "/x" not in hub.topics and "token" in w.ops()[-1]["msg"]
        await hub.receive(c, dumps({"op": "unsubscribe", "topic": "/t0"}))
        assert "/t0" not in hub.topics
        await hub.disconnect(c)
        assert set(hub.topics) == base  # everything the client brought in is gone
        # a topic another client advertises stays while that client is connected
        a, _ = connect(hub)
        b, _ = connect(hub)
        await hub.receive(
            a, dumps({"op": "advertise", "topic": "/chat", "type": "std_msgs/String"})
        )
        await hub.receive(b, dumps({"op": "subscribe", "topic": "/chat"}))
        await hub.disconnect(b)
        assert "/chat" in hub.topics
        await hub.disconnect(a)
        assert "/chat" not in hub.topics

    run(body)


def test_queued_bytes_are_bounded_per_connection() -> None:
    async def body() -> None:
        hub = RosbridgeHub(max_queued_bytes=50_000, max_backlog=10_000)
        hub.add_topic("/big", "std_msgs/String", server_owned=True)
        slow, _ = connect(hub, delay=5.0)  # never finishes a send in this test
        await hub.receive(slow, dumps({"op": "subscribe", "topic": "/big"}))
        payload = "y" * 10_000
        for _ in range(8):
            m = string_msg(payload)
            m.text("ros2")
            hub.publish("/big", m)
            await settle(0.001)
        await settle(0.05)
        assert slow.dropped and slow.key not in hub.connections
        assert slow.queued_bytes == 0  # released with its queues
        assert hub.dropped_slow == 1

    run(body)


def test_a_fault_in_a_handler_answers_with_a_status() -> None:
    async def body() -> None:
        hub = RosbridgeHub()

        async def handler(conn: Connection, msg: Any) -> TopicMessage | None:
            raise ZeroDivisionError("a bug")

        hub.add_topic("/augmap/edits", "std_msgs/String", handler=handler)
        c, w = connect(hub)
        await hub.receive(c, dumps({"op": "set_level", "level": "error"}))
        await hub.receive(
            c, dumps({"op": "publish", "id": 7, "topic": "/augmap/edits", "msg": {"data": "x"}})
        )
        (st,) = w.ops()
        assert st["op"] == "status" and st["id"] == 7 and "ZeroDivisionError" in st["msg"]
        assert not c.closed
        await hub.receive(
            c, '{"op": "publish", "topic": "/t", "msg": {"a": ' + "[" * 200 + "]" * 200 + "}}"
        )
        assert "nested deeper" in w.ops()[-1]["msg"]
        await hub.receive(c, b'{"op": "publish", "msg": {"data": "\\ud800"}}')
        assert "surrogate" in w.ops()[-1]["msg"]

    run(body)
