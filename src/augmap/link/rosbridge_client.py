"""The robot link over rosbridge: augmap as a *client* of the robot's ``rosbridge_server``.

Frames are the rosbridge v2 protocol as roslibpy sends them: ``advertise {op, id, type, topic,
latch, queue_size}``, ``publish {op, id, topic, msg, latch}``, ``subscribe {op, id, type, topic,
compression: "none", throttle_rate: 0, queue_length: 0}``, ``unsubscribe``/``unadvertise`` with
the ids used before; ids are ``<op>:<topic>:<n>``; type strings are ROS 2 (``pkg/msg/Type``).
Messages are JSON as rosbridge's ROS 2 message conversion writes them: time ``{sec, nanosec}``,
``uint8[]`` base64, other arrays lists, NaN/Inf ``null``; on input both time spellings and
``uint8[]`` as base64 or list are accepted.

The link's own interface is CDR (as for Zenoh): outbound CDR is decoded with rosbags and written
as JSON, inbound JSON is checked against the type's fields and encoded to CDR.

Reconnection: when the socket drops, the client retries with exponential back-off (``backoff``
doubling to ``max_backoff``, with jitter), then re-sends every advertise and subscribe and the
last message of each latched topic. Messages accepted while the socket is down wait in an outbox
(latched topics keep their newest message, others up to ``queue`` messages each; overflow is
counted) and go out after the reconnect; a frame whose send failed stays at the head of the outbox.
A send that succeeded only means the bytes reached the local socket: data frames sent within
``confirm`` seconds before a drop are sent again after the reconnect (at-least-once), so nothing
accepted is lost to a drop.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import math
import random
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from augmap.errors import InputError
from augmap.link.msgs import canonical_type, deserialize, serialize, typestore
from augmap.link.replay import Sender

_BYTE_TYPES = ("uint8", "byte", "char")
_BASE, _NAME, _ARRAY, _SEQ = 1, 2, 3, 4
_INTS = {"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "byte", "char"}
_FLOATS = {"float32", "float64"}


# -- JSON <-> messages ----------------------------------------------------------------------------
def _num(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def msg_to_json(msg: Any, msgtype: str) -> dict[str, Any]:
    """A rosbags message as rosbridge (ROS 2) JSON."""
    fielddefs = typestore().fielddefs
    _, fields = fielddefs[canonical_type(msgtype)]
    out: dict[str, Any] = {}
    for name, node in fields:
        out[name] = _value_to_json(getattr(msg, name), node)
    return out


def _value_to_json(v: Any, node: tuple[Any, Any]) -> Any:
    kind = int(node[0])
    if kind == _BASE:
        if isinstance(v, np.generic):
            v = v.item()
        return _num(v)
    if kind == _NAME:
        return msg_to_json(v, str(node[1]))
    inner = node[1][0]
    ik = int(inner[0])
    if ik == _BASE and inner[1][0] in _BYTE_TYPES:
        return base64.b64encode(np.asarray(v, dtype=np.uint8).tobytes()).decode("ascii")
    if ik == _BASE:
        arr = np.asarray(v)
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            return [_num(x) for x in arr.tolist()]
        return arr.tolist()
    return [msg_to_json(x, str(inner[1])) for x in v]


def json_to_msg(obj: Any, msgtype: str, where: str = "msg") -> Any:
    """rosbridge JSON -> a rosbags message; InputError names the field on anything off-type."""
    t = canonical_type(msgtype)
    store = typestore()
    if t not in store.fielddefs:
        raise InputError(f"{where}: unknown message type {t!r}")
    if not isinstance(obj, dict):
        raise InputError(f"{where}: expected an object for {t}, got {type(obj).__name__}")
    _, fields = store.fielddefs[t]
    names = {n for n, _ in fields}
    if t in ("builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration"):
        obj = {
            "sec": obj.get("sec", obj.get("secs", 0)),
            "nanosec": obj.get("nanosec", obj.get("nsecs", 0)),
        }
    elif t == "std_msgs/msg/Header":
        obj = {k: v for k, v in obj.items() if k != "seq"}
    extra = set(obj) - names
    if extra:
        raise InputError(f"{where}: unknown field(s) {', '.join(sorted(extra))} for {t}")
    kwargs = {}
    for name, node in fields:
        if name in obj:
            kwargs[name] = _value_from_json(obj[name], node, f"{where}.{name}")
        elif t == "geometry_msgs/msg/Quaternion" and name == "w":
            kwargs[name] = 1.0  # the ROS 2 default: the identity rotation
        else:
            kwargs[name] = _value_from_json(_MISSING, node, f"{where}.{name}")
    return store.types[t](**kwargs)


_MISSING = object()


def _default_base(typ: str) -> Any:
    if typ == "string":
        return ""
    if typ == "bool":
        return False
    return 0.0 if typ in _FLOATS else 0


def _base_from_json(v: Any, typ: str, where: str) -> Any:
    if v is _MISSING:
        return _default_base(typ)
    if v is None:
        if typ in _FLOATS:
            return math.nan
        return _default_base(typ)
    if typ == "string":
        if not isinstance(v, str):
            raise InputError(f"{where}: expected a string, got {v!r}"[:200])
        return v
    if typ == "bool":
        if not isinstance(v, bool):
            raise InputError(f"{where}: expected true/false, got {v!r}"[:200])
        return v
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f"{where}: expected a number, got {v!r}"[:200])
    if typ in _FLOATS:
        return float(v)
    if isinstance(v, float) and not v.is_integer():
        raise InputError(f"{where}: expected an integer, got {v}")
    return int(v)


_NP = {
    "int8": np.int8,
    "uint8": np.uint8,
    "byte": np.uint8,
    "char": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
    "bool": np.bool_,
}


def _value_from_json(v: Any, node: tuple[Any, Any], where: str) -> Any:
    kind = int(node[0])
    if kind == _BASE:
        return _base_from_json(v, str(node[1][0]), where)
    if kind == _NAME:
        return json_to_msg({} if v is None or v is _MISSING else v, str(node[1]), where)
    inner, size = node[1]
    ik = int(inner[0])
    if v is None or v is _MISSING:
        v = [] if kind == _SEQ else [_MISSING] * int(size)
    if ik == _BASE:
        typ = str(inner[1][0])
        if typ in _BYTE_TYPES and isinstance(v, str):
            try:
                arr = np.frombuffer(base64.b64decode(v, validate=True), dtype=np.uint8)
            except ValueError:
                raise InputError(f"{where}: not base64") from None
        elif typ == "string":
            if not isinstance(v, list):
                raise InputError(f"{where}: expected a list")
            out = [_base_from_json(x, "string", f"{where}[{i}]") for i, x in enumerate(v)]
            return out
        else:
            if not isinstance(v, list):
                raise InputError(f"{where}: expected a list, got {type(v).__name__}")
            vals = [_base_from_json(x, typ, f"{where}[{i}]") for i, x in enumerate(v)]
            try:
                arr = np.asarray(vals, dtype=_NP[typ])
            except (OverflowError, ValueError):
                raise InputError(f"{where}: value out of range for {typ}") from None
            if (
                typ in _INTS
                and len(vals) > 0
                and np.any(arr.astype(np.float64) != np.asarray(vals, dtype=np.float64))
            ):
                raise InputError(f"{where}: value out of range for {typ}")
        if kind == _ARRAY and len(arr) != int(size):
            raise InputError(f"{where}: expected {size} values, got {len(arr)}")
        return arr
    if not isinstance(v, list):
        raise InputError(f"{where}: expected a list")
    return [
        json_to_msg({} if x is _MISSING else x, str(inner[1]), f"{where}[{i}]")
        for i, x in enumerate(v)
    ]


def cdr_to_json(data: bytes, msgtype: str) -> dict[str, Any]:
    return msg_to_json(deserialize(data, msgtype), msgtype)


def json_to_cdr(obj: Any, msgtype: str, where: str = "msg") -> bytes:
    return serialize(json_to_msg(obj, msgtype, where), msgtype)


# -- the client -----------------------------------------------------------------------------------
@dataclass
class _Advert:
    topic: str
    type: str
    latched: bool
    last: dict[str, Any] | None = None


@dataclass
class _Sub:
    topic: str
    type: str
    callback: Callable[[str, bytes], None]


@dataclass
class ClientStats:
    published: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    bytes_out: int = 0
    bytes_in: int = 0
    callback_errors: int = 0
    connects: int = 0
    drops: int = 0
    overflow: int = 0
    bad_frames: int = 0
    resent: int = 0


class _Pub:
    def __init__(self, client: RosbridgeClient, advert: _Advert) -> None:
        self.client, self.advert = client, advert
        self.topic = advert.topic

    def put(self, payload: bytes) -> None:
        self.client.publish_cdr(self.advert.topic, payload)

    def matching(self) -> bool:
        return self.client.connected


class RosbridgeClient:
    """See the module doc. ``start()``, ``advertise``, ``subscribe``, ``close()``.

    Args:
        url: the robot's rosbridge server, ``ws://ROBOT:9090``.
        backoff: first reconnect delay (s); doubles up to ``max_backoff``.
        queue: messages kept per volatile topic while disconnected.
        record: if given, every frame sent is appended to it (as parsed JSON), for tests.
    """

    def __init__(
        self,
        url: str,
        backoff: float = 0.25,
        max_backoff: float = 8.0,
        queue: int = 1000,
        record: list[dict[str, Any]] | None = None,
        confirm: float = 1.0,
    ) -> None:
        if not url.startswith(("ws://", "wss://")):
            raise InputError(f"rosbridge URL must be ws://HOST:PORT, got {url!r}")
        self.url = url
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self.queue = int(queue)
        self.confirm = float(confirm)
        self.record = record
        self._unconfirmed: deque[tuple[float, tuple[str, dict[str, Any]]]] = deque()
        self.stats = ClientStats()
        self._adverts: dict[str, _Advert] = {}
        self._subs: dict[str, _Sub] = {}
        self._ids: dict[str, int] = {}
        self._active_ids: dict[tuple[str, str], str] = {}
        self._outbox: deque[tuple[str, dict[str, Any]]] = deque()
        self._per_topic: dict[str, int] = {}
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._wake: asyncio.Event | None = None
        self._closed = False
        self.connected = False
        self._ws: Any = None
        self._started = threading.Event()
        self._closing: asyncio.Future[Any] | None = None

    # -- life cycle --
    def start(self) -> None:
        self._thread = threading.Thread(
            target=self._thread_main, name="augmap-rosbridge", daemon=True
        )
        self._thread.start()
        self._started.wait(5.0)

    def wait_connected(self, timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.connected:
                return True
            time.sleep(0.02)
        return self.connected

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._kick)
        if self._thread is not None:
            self._thread.join(5.0)

    def __enter__(self) -> RosbridgeClient:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _kick(self) -> None:
        if self._wake is not None:
            self._wake.set()
        ws = self._ws
        if self._closed and ws is not None:
            self._closing = asyncio.ensure_future(ws.close())

    # -- the link interface --
    def _new_id(self, op: str, topic: str) -> str:
        n = self._ids.get(op, 0) + 1
        self._ids[op] = n
        return f"{op}:{topic}:{n}"

    def advertise(self, topic: str, msgtype: str, latched: bool = False) -> _Pub:
        t = canonical_type(msgtype)
        with self._lock:
            adv = self._adverts.get(topic)
            if adv is None:
                adv = _Advert(topic, t, latched)
                self._adverts[topic] = adv
                self._enqueue_control(self._advertise_frame(adv))
        return _Pub(self, adv)

    def subscribe(
        self,
        topic: str,
        msgtype: str,
        callback: Callable[[str, bytes], None],
        latched: bool = False,
    ) -> None:
        t = canonical_type(msgtype)
        with self._lock:
            self._subs[topic] = _Sub(topic, t, callback)
            self._enqueue_control(self._subscribe_frame(self._subs[topic]))

    def unsubscribe(self, topic: str) -> None:
        with self._lock:
            if self._subs.pop(topic, None) is not None:
                sid = self._active_ids.pop(("subscribe", topic), None)
                frame: dict[str, Any] = {"op": "unsubscribe", "topic": topic}
                if sid:
                    frame["id"] = sid
                self._enqueue_control(frame)

    def publish_cdr(self, topic: str, payload: bytes) -> None:
        with self._lock:
            adv = self._adverts.get(topic)
        if adv is None:
            raise InputError(f"rosbridge: publish on {topic} before advertise")
        msg = cdr_to_json(payload, adv.type)
        self.publish_json(topic, msg)

    def publish_json(self, topic: str, msg: dict[str, Any]) -> None:
        with self._lock:
            adv = self._adverts[topic]
            frame = {
                "op": "publish",
                "id": self._new_id("publish", topic),
                "topic": topic,
                "msg": msg,
                "latch": adv.latched,
            }
            if adv.latched:
                adv.last = msg
                # a newer latched value replaces one still waiting
                self._outbox = deque(
                    (k, f)
                    for k, f in self._outbox
                    if not (k == "data" and f.get("topic") == topic and f.get("op") == "publish")
                )
                self._per_topic[topic] = 0
            n = self._per_topic.get(topic, 0)
            if not adv.latched and n >= self.queue:
                for i, (k, f) in enumerate(self._outbox):
                    if k == "data" and f.get("topic") == topic:
                        del self._outbox[i]
                        break
                self.stats.overflow += 1
                n -= 1
            self._outbox.append(("data", frame))
            self._per_topic[topic] = n + 1
        self._notify()

    # -- frames --
    def _advertise_frame(self, adv: _Advert) -> dict[str, Any]:
        aid = self._new_id("advertise", adv.topic)
        self._active_ids[("advertise", adv.topic)] = aid
        return {
            "op": "advertise",
            "id": aid,
            "type": adv.type,
            "topic": adv.topic,
            "latch": adv.latched,
            "queue_size": 100,
        }

    def _subscribe_frame(self, sub: _Sub) -> dict[str, Any]:
        sid = self._new_id("subscribe", sub.topic)
        self._active_ids[("subscribe", sub.topic)] = sid
        return {
            "op": "subscribe",
            "id": sid,
            "type": sub.type,
            "topic": sub.topic,
            "compression": "none",
            "throttle_rate": 0,
            # sensor streams: every message, none dropped for a momentarily busy reader
            "queue_length": self.queue,
        }

    def _enqueue_control(self, frame: dict[str, Any]) -> None:
        # control frames go ahead of data still waiting (advertise before publish)
        idx = next((i for i, (k, _) in enumerate(self._outbox) if k == "data"), len(self._outbox))
        self._outbox.insert(idx, ("control", frame))
        self._notify()

    def _notify(self) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._kick)

    # -- the socket thread --
    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        self._wake = asyncio.Event()
        self._started.set()
        try:
            loop.run_until_complete(self._main())
        finally:
            loop.close()

    async def _main(self) -> None:
        import websockets

        delay = self.backoff
        first = True
        while not self._closed:
            try:
                async with websockets.connect(
                    self.url,
                    max_size=256 * 1024 * 1024,
                    open_timeout=5.0,
                    ping_interval=10.0,
                    ping_timeout=60.0,  # a robot busy for a while is not a dead robot
                ) as ws:
                    self._ws = ws
                    with self._lock:
                        if not first:
                            self._resend_state()
                        first = False
                    self.connected = True
                    self.stats.connects += 1
                    delay = self.backoff
                    reader = asyncio.ensure_future(self._reader(ws))
                    try:
                        await self._writer(ws, reader)
                    finally:
                        reader.cancel()
                        with contextlib.suppress(BaseException):
                            await reader
            except Exception:  # refused, reset, timed out, closed: all mean reconnect
                pass
            was = self.connected
            self.connected = False
            self._ws = None
            with self._lock:  # frames the peer may not have read: at the head, in order
                recent = [it for t, it in self._unconfirmed if t >= time.monotonic() - self.confirm]
                self._unconfirmed.clear()
                for it in reversed(recent):
                    self._outbox.appendleft(it)
                    self.stats.resent += 1
            if self._closed:
                break
            if was:
                self.stats.drops += 1
            wait = delay * (0.75 + 0.5 * random.random())
            delay = min(delay * 2.0, self.max_backoff)
            assert self._wake is not None
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), timeout=wait)

    def _resend_state(self) -> None:
        """After a reconnect (lock held): advertise and subscribe again, re-latch last values."""
        data = [(k, f) for k, f in self._outbox if k == "data"]
        latched_waiting = {f["topic"] for _, f in data if f.get("op") == "publish"}
        ctl: list[tuple[str, dict[str, Any]]] = []
        for adv in self._adverts.values():
            ctl.append(("control", self._advertise_frame(adv)))
        for sub in self._subs.values():
            ctl.append(("control", self._subscribe_frame(sub)))
        relatch = []
        for adv in self._adverts.values():
            if adv.latched and adv.last is not None and adv.topic not in latched_waiting:
                relatch.append(
                    (
                        "data",
                        {
                            "op": "publish",
                            "id": self._new_id("publish", adv.topic),
                            "topic": adv.topic,
                            "msg": adv.last,
                            "latch": True,
                        },
                    )
                )
        self._outbox = deque(ctl + relatch + data)

    async def _writer(self, ws: Any, reader: asyncio.Future[None]) -> None:
        assert self._wake is not None
        while not self._closed and not reader.done():
            with self._lock:
                item = self._outbox[0] if self._outbox else None
            if item is None:
                self._wake.clear()
                with self._lock:
                    empty = not self._outbox
                if empty:
                    waiter: asyncio.Future[Any] = asyncio.ensure_future(self._wake.wait())
                    await asyncio.wait([waiter, reader], return_when=asyncio.FIRST_COMPLETED)
                    waiter.cancel()
                continue
            kind, frame = item
            text = json.dumps(frame, ensure_ascii=True, allow_nan=False, separators=(",", ":"))
            await ws.send(text)  # raises on a dropped socket: the frame stays in the outbox
            with self._lock:
                if self._outbox and self._outbox[0] is item:
                    self._outbox.popleft()
                if kind == "data":
                    now = time.monotonic()
                    self._unconfirmed.append((now, item))
                    while self._unconfirmed and self._unconfirmed[0][0] < now - self.confirm:
                        self._unconfirmed.popleft()
                    t = frame["topic"]
                    self._per_topic[t] = max(0, self._per_topic.get(t, 1) - 1)
                    self.stats.published[t] = self.stats.published.get(t, 0) + 1
            self.stats.bytes_out += len(text)
            if self.record is not None:
                self.record.append(json.loads(text))
        if self._closed:
            await ws.close()

    async def _reader(self, ws: Any) -> None:
        async for frame in ws:
            self.stats.bytes_in += len(frame)
            try:
                op = json.loads(frame)
            except ValueError:
                self.stats.bad_frames += 1
                continue
            if not isinstance(op, dict) or op.get("op") != "publish":
                continue
            topic = op.get("topic")
            with self._lock:
                sub = self._subs.get(topic) if isinstance(topic, str) else None
            if sub is None:
                continue
            self.stats.received[sub.topic] = self.stats.received.get(sub.topic, 0) + 1
            try:
                data = json_to_cdr(op.get("msg", {}), sub.type, f"{sub.topic}: msg")
                sub.callback(sub.topic, data)
            except Exception:
                self.stats.callback_errors += 1


class RosbridgeSender(Sender):
    """``augmap replay --rosbridge``: the replay's sender over a :class:`RosbridgeClient`."""

    def __init__(self, url: str) -> None:
        self.client = RosbridgeClient(url)
        self.client.start()
        if not self.client.wait_connected(10.0):
            self.client.close()
            raise InputError(f"{url}: no rosbridge server answered")

    def advertise(self, topic: str, msgtype: str, latched: bool) -> Callable[[bytes], None]:
        return self.client.advertise(topic, msgtype, latched).put

    def wait_subscribers(self, topics: list[tuple[str, str]], timeout: float) -> list[str]:
        for t, m in topics:
            self.client.advertise(t, m, t in ("/tf_static", "/map"))
        return []

    def close(self) -> None:
        end = time.monotonic() + 30.0
        while time.monotonic() < end:  # let the outbox drain
            with self.client._lock:
                if not self.client._outbox:
                    break
            time.sleep(0.05)
        self.client.close()
