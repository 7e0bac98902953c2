"""A Foxglove WebSocket protocol client (foxglove.sdk.v1), written from the protocol spec.

It decodes protobuf messages with the schema each channel advertises (a FileDescriptorSet), not
with augmap's own code, so the tests check what a Foxglove app would receive.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"


def message_class(schema_name: str, schema_b64: str) -> Any:
    """The protobuf class of ``schema_name`` from a base64 FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class FoxgloveClient:
    """Connect, list channels and services, subscribe, publish and call services."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self._conn = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=timeout, max_size=None)
        self.ws = self._conn.__enter__()
        self.timeout = timeout
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self.messages: list[tuple[int, int, bytes]] = []  # (subscription id, time, payload)
        self.responses: dict[int, bytes] = {}
        self.errors: dict[int, str] = {}
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._next = 1

    def close(self) -> None:
        self._conn.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            op = frame[0]
            if op == 1:  # message data
                sub, ts = struct.unpack_from("<IQ", frame, 1)
                self.messages.append((sub, ts, bytes(frame[13:])))
            elif op == 3:  # service call response
                _sid, call, n = struct.unpack_from("<III", frame, 1)
                self.responses[call] = bytes(frame[13 + n :])
            return
        msg = json.loads(frame)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[int(ch["id"])] = ch
        elif op == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(int(cid), None)
        elif op == "advertiseServices":
            for sv in msg["services"]:
                self.services[sv["name"]] = sv
        elif op == "status":
            self.statuses.append(msg)
        elif op == "serviceCallFailure":
            self.errors[int(msg["callId"])] = str(msg.get("message"))

    def pump(self, until: Any, timeout: float | None = None) -> bool:
        """Read frames until ``until()`` holds (True) or the timeout passes (False)."""
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        while not until():
            left = end - time.monotonic()
            if left <= 0:
                return False
            try:
                self._handle(self.ws.recv(timeout=min(left, 0.2)))
            except TimeoutError:
                continue
        return True

    def channel(self, topic: str) -> dict[str, Any]:
        assert self.pump(lambda: any(c["topic"] == topic for c in self.channels.values()))
        return next(c for c in self.channels.values() if c["topic"] == topic)

    def subscribe(self, topic: str) -> int:
        ch = self.channel(topic)
        sid = self._next
        self._next += 1
        self._subs[sid] = int(ch["id"])
        self.ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": sid, "channelId": ch["id"]}]})
        )
        return sid

    def decoded(self, sid: int) -> list[Any]:
        ch = self.channels[self._subs[sid]]
        cls = (
            message_class(ch["schemaName"], ch["schema"]) if ch["encoding"] == "protobuf" else None
        )
        out = []
        for s, _t, payload in self.messages:
            if s == sid:
                out.append(cls.FromString(payload) if cls else json.loads(payload))
        return out

    def wait_message(
        self, sid: int, pred: Any = lambda m: True, timeout: float | None = None
    ) -> Any:
        found: list[Any] = []

        def done() -> bool:
            found[:] = [m for m in self.decoded(sid) if pred(m)]
            return bool(found)

        assert self.pump(done, timeout), f"no matching message on subscription {sid}"
        return found[-1]

    def advertise(self, topic: str, encoding: str = "json", schema_name: str = "") -> int:
        cid = self._next
        self._next += 1
        self.ws.send(
            json.dumps(
                {
                    "op": "advertise",
                    "channels": [
                        {"id": cid, "topic": topic, "encoding": encoding, "schemaName": schema_name}
                    ],
                }
            )
        )
        return cid

    def publish(self, cid: int, obj: Any) -> None:
        payload = obj if isinstance(obj, bytes) else json.dumps(obj).encode()
        self.ws.send(struct.pack("<BI", 1, cid) + payload)

    def call(self, name: str, request: Any, timeout: float | None = None) -> Any:
        assert self.pump(lambda: name in self.services), f"service {name} not advertised"
        sv = self.services[name]
        call = self._next
        self._next += 1
        enc = b"json"
        payload = json.dumps(request).encode()
        self.ws.send(struct.pack("<BIII", 2, int(sv["id"]), call, len(enc)) + enc + payload)
        self.pump(lambda: call in self.responses or call in self.errors, timeout)
        if call in self.errors:
            raise RuntimeError(self.errors[call])
        return json.loads(self.responses[call])
