"""The rosbridge v2 protocol, server side, as roslib 2.x, roslibpy 2.x and ROS# use it unchanged.

(One file of about 1000 lines on purpose: it is the protocol's state machine, messages,
subscriptions, fragments, services and connections together, read as a whole against
rosbridge_suite's ``protocol.py`` and the project's rosbridge notes.)

One :class:`RosbridgeHub` holds the topics (with their latched last message), the services (the
server's own and those advertised by clients) and the connections. A :class:`Connection` is one
websocket; each (connection, topic) pair has one sender task that keeps to the subscription's
``throttle_rate`` and ``queue_length`` (rosbridge's subscription modifiers), so a slow client never
stalls the others: its queue overflows and the connection is closed.

Protocol details follow the reference server (rosbridge_suite) and the project's rosbridge notes:
JSON in text frames out, text or binary frames in; bad input is logged and dropped, the socket
stays open; ``publish`` echoes the topic spelled as the client subscribed it; latched topics send
their last message on every subscribe; ``service_response`` echoes ``id`` and ``service``; no
``status`` is sent before a ``set_level``; ``png`` compression and outbound fragmentation are done
only when the connection asked for them.

Limits per connection (all freed when it closes): topics it brings into existence (subscribing
to or advertising a topic nobody else has), subscriptions, services and pending calls; bytes of
unfinished inbound fragments (and fragments left unfinished for :data:`FRAGMENT_TTL` seconds are
dropped); bytes of messages queued for it (past the limit it counts as too slow and is closed).
A topic no connection subscribes to or advertises, and which the server does not offer, is
forgotten. Inbound JSON is bounded (:func:`augmap.jsonio.loads_bounded`). Any error in a
frame, including a fault of the server itself, ends in a ``status`` (after ``set_level``) or a
failed ``service_response``; the connection stays open.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import io
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from starlette.websockets import WebSocket, WebSocketDisconnect

from augmap.errors import AugmapError, InputError
from augmap.jsonio import loads_bounded
from augmap.server.rosmsg import (
    POSE_STAMPED,
    STRING,
    Dialect,
    convert_dialect,
    dumps,
    normalise_name,
    normalise_type,
    parse_header,
    type_dialect,
)

log = logging.getLogger("augmap.rosbridge")

COMPRESSION_RANK = {"none": 0, "png": 1, "cbor": 2, "cbor-raw": 3}
#: Seconds an unfinished inbound fragmented message is kept.
FRAGMENT_TTL = 60.0
#: Unfinished fragmented messages one connection may have at once.
MAX_FRAGMENTED = 16
STATUS_LEVELS = {"info": 0, "warning": 1, "error": 2, "none": 3}
#: ops a client may send (rosbridge v2); ``auth`` (ROS 1 only) is accepted and ignored.
CLIENT_OPS = frozenset(
    {
        "subscribe",
        "unsubscribe",
        "advertise",
        "unadvertise",
        "publish",
        "call_service",
        "advertise_service",
        "unadvertise_service",
        "service_response",
        "set_level",
        "fragment",
        "auth",
    }
)


class ProtocolError(InputError):
    """A frame that cannot be handled: bad JSON, unknown op, missing or mis-typed field."""


class AuthError(AugmapError):
    """A write (publish, service call) from a connection without the server's token."""


# -- messages --
class TopicMessage:
    """One message on a topic, rendered to JSON text lazily, once per dialect, then shared.

    Args:
        render: dialect -> the ``msg`` JSON text (not the ``publish`` envelope).
        version: the session version it shows (for logs and latency measurement), if any.
    """

    __slots__ = ("_cache", "_render", "created", "size_hint", "version")

    def __init__(
        self, render: Callable[[Dialect], str], version: int | None = None, size_hint: int = 0
    ) -> None:
        self._render = render
        self._cache: dict[str, str] = {}
        self.version = version
        self.created = time.monotonic()
        self.size_hint = size_hint

    def text(self, dialect: Dialect) -> str:
        """The frame's JSON text in ``dialect``, rendered once and cached."""
        t = self._cache.get(dialect)
        if t is None:
            t = self._render(dialect)
            self._cache[dialect] = t
        return t

    @property
    def size(self) -> int:
        """Bytes of the rendered text (the hint until it is rendered), for queue accounting."""
        return max((len(t) for t in self._cache.values()), default=self.size_hint)

    @staticmethod
    def from_json(msg: Any) -> TopicMessage:
        """A message of any type given as a JSON value; times/headers follow each dialect."""
        m = TopicMessage(lambda d: dumps(convert_dialect(msg, d)))
        m.size_hint = len(m.text("ros2"))
        return m


def publish_frame(topic_spelling: str, msg_text: str) -> str:
    """The ``publish`` op around already-rendered message text (no id, as the reference)."""
    return '{"op":"publish","topic":' + dumps(topic_spelling) + ',"msg":' + msg_text + "}"


def png_frame(text: str) -> str:
    """rosbridge PNG compression: the JSON text as pixels of an 8-bit RGB PNG, base64."""
    import numpy as np
    from PIL import Image

    raw = text.encode("utf-8")
    n = len(raw)
    w = max(1, math.floor(math.sqrt(n / 3)))
    h = max(1, math.ceil(n / 3 / w))
    buf = raw + b"\n" * (w * h * 3 - n)
    img = Image.fromarray(np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3), "RGB")
    out = io.BytesIO()
    img.save(out, format="PNG", compress_level=6)
    return dumps({"op": "png", "data": base64.b64encode(out.getvalue()).decode("ascii")})


def fragment_frames(text: str, size: int, frag_id: str) -> list[str]:
    """Split a frame into rosbridge ``fragment`` ops of at most ``size`` characters of data."""
    total = math.ceil(len(text) / size)
    return [
        dumps(
            {
                "op": "fragment",
                "id": frag_id,
                "data": text[i * size : (i + 1) * size],
                "num": i,
                "total": total,
            }
        )
        for i in range(total)
    ]


# -- topics, subscriptions --
TopicHandler = Callable[["Connection", Any], Awaitable["TopicMessage | None"]]
ServiceHandler = Callable[["Connection", Any], Awaitable[tuple[bool, Any]]]


@dataclass
class Topic:
    """A topic known to the hub.

    Attributes:
        name: normalised name (``/map``).
        type: normalised type (``nav_msgs/OccupancyGrid``) or None until someone names it.
        latched: new subscribers get ``last`` at once.
        handler: for topics the server consumes (edits, poses): validates and applies a client's
            publish and returns what to relay (None: relay nothing). Without a handler a publish
            is relayed as-is to the topic's subscribers.
        server_owned: only the server publishes (clients get an error).
    """

    name: str
    type: str | None = None
    latched: bool = False
    handler: TopicHandler | None = None
    server_owned: bool = False
    last: TopicMessage | None = None
    groups: dict[int, SubGroup] = field(default_factory=dict)
    #: offered by the server (kept for the hub's life); client topics live while used
    server: bool = False
    advertisers: set[int] = field(default_factory=set)


@dataclass
class Subscription:
    """One ``subscribe`` op of a client: its id, topic spelling, type and delivery options."""

    sid: str
    spelling: str
    type: str | None
    throttle_ms: int
    queue_length: int
    compression: str
    dialect: Dialect


@dataclass(frozen=True, slots=True)
class _Queued:
    msg: TopicMessage
    size_hint_queued: int


class SubGroup:
    """Every subscription of one connection to one topic, and the sender that serves them."""

    def __init__(self, conn: Connection, topic: Topic) -> None:
        self.conn = conn
        self.topic = topic
        self.subs: dict[str, Subscription] = {}
        self.order: list[str] = []
        self.queue: deque[_Queued] = deque()
        self.wake = asyncio.Event()
        self.last_sent = -math.inf
        self.task: asyncio.Task[None] | None = None

    # the reference merges several subscriptions: min throttle, min queue, strongest compression
    @property
    def throttle_s(self) -> float:
        """The shortest throttle of the subscriptions (s)."""
        return min(s.throttle_ms for s in self.subs.values()) / 1000.0

    @property
    def queue_length(self) -> int:
        """The shortest queue length of the subscriptions (0: no queue)."""
        return min(s.queue_length for s in self.subs.values())

    @property
    def latest(self) -> Subscription:
        """The newest subscription (its dialect and spelling are used for sending)."""
        return self.subs[self.order[-1]]

    @property
    def compression(self) -> str:
        """The strongest compression any subscription asked for."""
        return max((s.compression for s in self.subs.values()), key=lambda c: COMPRESSION_RANK[c])

    def add(self, sub: Subscription) -> None:
        """Add or renew a subscription (it becomes the newest)."""
        self.subs[sub.sid] = sub
        if sub.sid in self.order:
            self.order.remove(sub.sid)
        self.order.append(sub.sid)
        self._resize()

    def remove(self, sid: str) -> None:
        """Drop a subscription by id."""
        self.subs.pop(sid, None)
        if sid in self.order:
            self.order.remove(sid)
        if self.subs:
            self._resize()

    def _resize(self) -> None:
        n = self.queue_length
        maxlen = n if n > 0 else None
        if self.queue.maxlen != maxlen:
            kept = list(self.queue)[-maxlen:] if maxlen else list(self.queue)
            self._clear()
            self.queue = deque(maxlen=maxlen)
            for q in kept:
                self._append(q.msg)

    def _append(self, msg: TopicMessage) -> None:
        if self.queue.maxlen is not None and len(self.queue) == self.queue.maxlen:
            self.conn.queued_bytes -= self.queue[0].size_hint_queued
        size = msg.size
        self.queue.append(_Queued(msg, size))
        self.conn.queued_bytes += size

    def _clear(self) -> None:
        self.conn.queued_bytes -= sum(q.size_hint_queued for q in self.queue)
        self.queue.clear()

    def _pop(self) -> TopicMessage:
        q = self.queue.popleft()
        self.conn.queued_bytes -= q.size_hint_queued
        return q.msg

    def close(self) -> None:
        """Stop the sender and release what is queued."""
        if self.task:
            self.task.cancel()
        self._clear()

    def offer(self, msg: TopicMessage, immediate: bool = False) -> bool:
        """Queue a message for this connection; False when the connection is too slow."""
        gap = self.throttle_s
        if (
            not immediate
            and gap > 0
            and self.queue_length == 0
            and time.monotonic() - self.last_sent < gap
        ):
            if not self.topic.latched:
                return True  # throttled with no queue: dropped, as the reference does
            self._clear()  # latched: keep only the newest, sent when the gap ends
        self._append(msg)
        if self.queue.maxlen is None and len(self.queue) > self.conn.hub.max_backlog:
            return False
        if self.conn.queued_bytes > self.conn.hub.max_queued_bytes:
            return False
        self.wake.set()
        return True

    async def run(self) -> None:
        """Send queued messages, honouring the throttle, until cancelled or the client closes."""
        try:
            while True:
                await self.wake.wait()
                if not self.queue:
                    self.wake.clear()
                    continue
                gap = self.throttle_s
                if gap > 0:
                    wait = self.last_sent + gap - time.monotonic()
                    if wait > 0:
                        await asyncio.sleep(wait)
                if not self.queue or not self.subs:
                    continue
                msg = self._pop()
                sub = self.latest
                text = publish_frame(sub.spelling, msg.text(sub.dialect))
                self.last_sent = time.monotonic()
                await self.conn.send_frame(text, self.compression)
        except asyncio.CancelledError:
            raise
        except Exception:  # a dead socket: the connection's reader cleans up
            log.debug("sender for %s stopped", self.topic.name, exc_info=True)


# -- connections --
SendText = Callable[[str], Awaitable[None]]
CloseFn = Callable[[int, str], Awaitable[None]]


class Connection:
    """One client websocket speaking rosbridge v2.

    Args:
        hub: the hub it belongs to.
        send_text: sends one text frame.
        close: closes the socket (code, reason).
        dialect: the endpoint's dialect (used when a subscription's type does not say).
        dialect_forced: the endpoint path fixed the dialect (``/ros1``, ``/ros2``): type strings
            do not change it.
        can_write: False for connections without the server token (publish/calls refused).
        peer: for logs.
    """

    _ids = itertools.count(1)

    def __init__(
        self,
        hub: RosbridgeHub,
        send_text: SendText,
        close: CloseFn,
        dialect: Dialect,
        can_write: bool = True,
        peer: str = "?",
        dialect_forced: bool = False,
    ) -> None:
        self.hub = hub
        self.dialect_forced = dialect_forced
        self.key = next(self._ids)
        self._send_text = send_text
        self._close = close
        self.dialect: Dialect = dialect
        self.can_write = can_write
        self.peer = peer
        self.groups: dict[str, SubGroup] = {}
        self.adverts: dict[str, dict[str, str]] = {}  # topic -> {advert id: type}
        self.services: set[str] = set()
        self.fragment_size: int | None = hub.fragment_size
        self.status_level: int | None = None
        self.closed = False
        self.dropped = False
        self._lock = asyncio.Lock()
        self._frag_n = itertools.count(1)
        self._inbound_fragments: dict[str, tuple[int, dict[int, str], float]] = {}
        self.fragment_bytes = 0
        self.queued_bytes = 0
        self.created_topics: set[str] = set()
        self.pending_calls = 0

    async def send_frame(self, text: str, compression: str = "none") -> None:
        """Send a frame (png-compressed or fragmented when asked); drop the client if it stalls."""
        if self.closed:
            return
        frames = [text]
        if compression == "png":
            frames = [png_frame(text)]
        elif self.fragment_size and len(text) > self.fragment_size:
            frames = fragment_frames(
                text, self.fragment_size, f"augmap:{self.key}:{next(self._frag_n)}"
            )
        try:
            async with self._lock:
                for f in frames:
                    await asyncio.wait_for(self._send_text(f), timeout=self.hub.send_timeout)
        except TimeoutError:
            log.warning(
                "rosbridge client %s: a send took over %.1f s", self.peer, self.hub.send_timeout
            )
            self.hub._drop_slow(self)
        except Exception:
            self.closed = True

    async def send_json(self, obj: dict[str, Any]) -> None:
        """Send a JSON object as one text frame (fragmented when configured)."""
        await self.send_frame(dumps(obj))

    async def status(self, level: str, msg: str, op_id: Any = None) -> None:
        """A ``status`` op, sent only after a ``set_level`` (roslibpy chokes on it)."""
        if self.status_level is None or STATUS_LEVELS[level] < self.status_level:
            return
        out: dict[str, Any] = {"op": "status", "level": level, "msg": msg}
        if op_id is not None:
            out["id"] = op_id
        await self.send_json(out)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        """Close the websocket once (later calls do nothing)."""
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(Exception):
            await self._close(code, reason)

    def receive_fragment(self, op: dict[str, Any]) -> str | None:
        """Collect a client fragment; the joined frame once all parts are in."""
        fid = op.get("id")
        data, num, total = op.get("data"), op.get("num"), op.get("total")
        if not isinstance(fid, str | int) or not isinstance(data, str):
            raise ProtocolError("fragment: 'id' and string 'data' are required")
        if not isinstance(num, int) or not isinstance(total, int) or not 0 <= num < total:
            raise ProtocolError(f"fragment: bad num/total {num!r}/{total!r}")
        key = str(fid)[:200]
        self._expire_fragments()
        if key not in self._inbound_fragments and len(self._inbound_fragments) >= MAX_FRAGMENTED:
            raise ProtocolError(
                f"fragment: {MAX_FRAGMENTED} messages are being reassembled already"
            )
        n, parts, t0 = self._inbound_fragments.get(key, (total, {}, time.monotonic()))
        if n != total:
            raise ProtocolError(f"fragment {key}: total changed from {n} to {total}")
        limit = min(self.hub.max_inbound, self.hub.max_fragment_bytes)
        grown = len(data) - len(parts.get(num, ""))
        if self.fragment_bytes + grown > limit:
            self._drop_fragments(key)
            raise ProtocolError(
                f"fragment {key}: unfinished fragments of this connection exceed {limit} bytes"
            )
        parts[num] = data
        self.fragment_bytes += grown
        self._inbound_fragments[key] = (n, parts, t0)
        if len(parts) < total:
            return None
        self._drop_fragments(key)
        return "".join(parts[i] for i in range(total))

    def _drop_fragments(self, key: str) -> None:
        entry = self._inbound_fragments.pop(key, None)
        if entry is not None:
            self.fragment_bytes -= sum(len(p) for p in entry[1].values())

    def _expire_fragments(self) -> None:
        now = time.monotonic()
        for k, (_, _, t0) in list(self._inbound_fragments.items()):
            if now - t0 > FRAGMENT_TTL:
                log.info(
                    "rosbridge %s: fragment %s unfinished after %.0f s", self.peer, k, now - t0
                )
                self._drop_fragments(k)

    def release(self) -> None:
        """Free what the connection holds (fragments); its queues go with its groups."""
        self._inbound_fragments.clear()
        self.fragment_bytes = 0


# -- the hub --
def _opt_int(op: dict[str, Any], key: str, default: int, lo: int = 0) -> int:
    v = op.get(key, default)
    if v is None:
        return default
    if isinstance(v, bool) or not isinstance(v, int):
        raise ProtocolError(f"{op.get('op')}: field '{key}' must be an integer, got {v!r}")
    if v < lo:
        raise ProtocolError(f"{op.get('op')}: field '{key}' must be >= {lo}, got {v}")
    return v


def _opt_bool(op: dict[str, Any], key: str) -> bool:
    v = op.get(key, False)
    if v is None:
        return False
    if not isinstance(v, bool):
        raise ProtocolError(f"{op.get('op')}: field '{key}' must be a boolean, got {v!r}")
    return v


def _req_str(op: dict[str, Any], key: str) -> str:
    v = op.get(key)
    if not isinstance(v, str) or not v:
        raise ProtocolError(f"{op.get('op')}: field '{key}' is required (a string), got {v!r}")
    return v


def _id(op: dict[str, Any]) -> Any:
    v = op.get("id")
    if v is None or (isinstance(v, str | int) and not isinstance(v, bool)):
        return v
    raise ProtocolError(
        f"{op.get('op')}: field 'id' must be a string, an integer or null, got {v!r}"
    )


def _sid(op: dict[str, Any], topic: str) -> str:
    v = _id(op)
    return f"__anon__:{topic}" if v is None else f"{type(v).__name__}:{v}"


@dataclass
class _Service:
    name: str
    type: str | None
    handler: ServiceHandler | None = None
    provider: Connection | None = None
    read_only: bool = False  # a query (rosapi): callable without the token


@dataclass
class _PendingCall:
    caller: Connection
    call_id: Any
    service_spelling: str
    provider: Connection
    timer: asyncio.TimerHandle | None = None


class RosbridgeHub:
    """Topics, services and connections of one rosbridge endpoint.

    Args:
        default_dialect: what the plain endpoint speaks when a type string does not say.
        fragment_size: split outgoing frames longer than this (None: never, unless a client sends
            ``fragment_size``); roslibpy and ROS# cannot reassemble fragments.
        max_backlog: messages queued for one (connection, topic) without ``queue_length`` before
            the connection counts as too slow and is closed.
        send_timeout: seconds a single frame may take to go out before the client is dropped.
        max_inbound: largest inbound message (bytes), fragments included.
        relay_unknown: relay publishes to topics the server does not own between clients.
        max_topics_per_connection: topics one connection may bring into existence.
        max_fragment_bytes: bytes of unfinished inbound fragments one connection may hold.
        max_queued_bytes: bytes queued for one connection before it counts as too slow.
    """

    def __init__(
        self,
        default_dialect: Dialect = "ros2",
        fragment_size: int | None = None,
        max_backlog: int = 256,
        send_timeout: float = 5.0,
        max_inbound: int = 64 * 1024 * 1024,
        relay_unknown: bool = True,
        max_topics_per_connection: int = 256,
        max_fragment_bytes: int = 64 * 1024 * 1024,
        max_queued_bytes: int = 256 * 1024 * 1024,
    ) -> None:
        self.default_dialect: Dialect = default_dialect
        self.fragment_size = fragment_size
        self.max_backlog = max_backlog
        self.send_timeout = send_timeout
        self.max_inbound = max_inbound
        self.relay_unknown = relay_unknown
        self.max_topics_per_connection = max_topics_per_connection
        self.max_fragment_bytes = max_fragment_bytes
        self.max_queued_bytes = max_queued_bytes
        #: subscriptions, services or pending calls one connection may hold (each)
        self.max_items_per_connection = 4 * max_topics_per_connection
        self.topics: dict[str, Topic] = {}
        self.services: dict[str, _Service] = {}
        self.connections: dict[int, Connection] = {}
        self._pending: dict[str, _PendingCall] = {}
        self._req_n = itertools.count()
        self.dropped_slow = 0

    # -- server side API --
    def add_topic(
        self,
        name: str,
        type_: str,
        latched: bool = False,
        handler: TopicHandler | None = None,
        server_owned: bool = False,
    ) -> Topic:
        """Declare a topic with its message type; ``handler`` receives client publications."""
        t = self._topic(normalise_name(name))
        t.type = normalise_type(type_)
        t.latched = latched
        t.handler = handler
        t.server_owned = server_owned
        t.server = True
        return t

    def add_service(
        self, name: str, type_: str, handler: ServiceHandler, read_only: bool = False
    ) -> None:
        """Offer a service the server answers; ``read_only`` ones (queries that change
        nothing) may be called without the token, as reads stay open."""
        n = normalise_name(name, "service")
        self.services[n] = _Service(n, normalise_type(type_), handler=handler, read_only=read_only)

    def publish(self, name: str, msg: TopicMessage) -> None:
        """Send a message to every subscriber of a topic (and latch it if the topic latches)."""
        n = normalise_name(name)
        t = self.topics.get(n)
        if t is None:
            t = self._topic(n)
            t.server = True
        if t.latched:
            t.last = msg
        for g in list(t.groups.values()):
            if not g.offer(msg):
                self._drop_slow(g.conn)

    def has_subscribers(self, name: str) -> bool:
        """Whether any client subscribes to the topic."""
        t = self.topics.get(normalise_name(name))
        return bool(t and t.groups)

    def _topic(self, name: str) -> Topic:
        t = self.topics.get(name)
        if t is None:
            t = self.topics[name] = Topic(name)
        return t

    def _client_topic(self, conn: Connection, name: str) -> Topic:
        """A topic a client names (subscribe, advertise): created within the client's limit."""
        t = self.topics.get(name)
        if t is not None:
            return t
        if len(conn.created_topics) >= self.max_topics_per_connection:
            raise ProtocolError(
                f"{name}: this connection has created {self.max_topics_per_connection} topics "
                "already (the limit per connection)"
            )
        conn.created_topics.add(name)
        return self._topic(name)

    def _forget_if_unused(self, name: str) -> None:
        t = self.topics.get(name)
        if t is not None and not t.server and not t.groups and not t.advertisers:
            del self.topics[name]

    def _check_items(self, conn: Connection, n: int, what: str) -> None:
        if n >= self.max_items_per_connection:
            raise ProtocolError(
                f"{what}: this connection holds {n} already (the limit per connection)"
            )

    def _drop_slow(self, conn: Connection) -> None:
        """Disconnect a client that cannot keep up (its queue overflowed or a send stalled)."""
        if conn.dropped:
            return
        conn.dropped = True
        self.dropped_slow += 1
        log.warning("rosbridge client %s fell behind: dropped", conn.peer)
        self.connections.pop(conn.key, None)
        for g in conn.groups.values():
            g.topic.groups.pop(conn.key, None)
            g.close()

        async def drop() -> None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(conn.close(1008, "client too slow"), self.send_timeout)
            conn.closed = True
            await self.disconnect(conn)

        asyncio.get_running_loop().create_task(drop())

    # -- connection lifecycle --
    def connect(self, conn: Connection) -> None:
        """Register a new client connection."""
        self.connections[conn.key] = conn

    async def disconnect(self, conn: Connection) -> None:
        """Drop the connection's subscriptions, adverts, services; fail calls it was serving."""
        conn.closed = True
        self.connections.pop(conn.key, None)
        touched = set(conn.groups) | set(conn.adverts) | conn.created_topics
        for g in list(conn.groups.values()):
            g.topic.groups.pop(conn.key, None)
            g.close()
        conn.groups.clear()
        for name in conn.adverts:
            t = self.topics.get(name)
            if t is not None:
                t.advertisers.discard(conn.key)
        conn.adverts.clear()
        conn.created_topics.clear()
        conn.release()
        for name in touched:
            self._forget_if_unused(name)
        for name in list(conn.services):
            s = self.services.get(name)
            if s and s.provider is conn:
                del self.services[name]
        for rid, p in list(self._pending.items()):
            if p.provider is conn:
                await self._finish_call(
                    rid, False, f"service provider for {p.service_spelling} disconnected"
                )
            elif p.caller is conn:
                self._pending.pop(rid, None)
                conn.pending_calls -= 1
                if p.timer:
                    p.timer.cancel()

    # -- inbound --
    async def receive(self, conn: Connection, frame: str | bytes) -> None:
        """Handle one inbound frame; bad input is logged (and reported if asked), never fatal."""
        op: dict[str, Any] | None = None
        try:
            if isinstance(frame, bytes):
                try:
                    frame = frame.decode("utf-8")
                except UnicodeDecodeError:
                    raise ProtocolError("binary frame is not UTF-8 JSON") from None
            if len(frame) > self.max_inbound:
                raise ProtocolError(f"message of {len(frame)} bytes exceeds {self.max_inbound}")
            try:
                obj = loads_bounded(frame, "message", max_bytes=self.max_inbound + 1)
            except InputError as e:
                raise ProtocolError(str(e)) from None
            if not isinstance(obj, dict) or not isinstance(obj.get("op"), str):
                raise ProtocolError("a message must be a JSON object with a string 'op'")
            op = obj
            await self._dispatch(conn, op)
        except (AugmapError, ValueError) as e:
            name = op.get("op") if op else None
            log.info("rosbridge %s: %s dropped: %s", conn.peer, name or "frame", e)
            await conn.status("error", str(e), _safe_id(op))
        except asyncio.CancelledError:
            raise
        except Exception as e:  # a fault of the server: reported, the connection stays open
            name = op.get("op") if op else None
            log.exception("rosbridge %s: %s failed", conn.peer, name or "frame")
            await conn.status("error", f"internal error: {type(e).__name__}", _safe_id(op))

    async def _dispatch(self, conn: Connection, op: dict[str, Any]) -> None:
        kind = op["op"]
        if kind not in CLIENT_OPS:
            raise ProtocolError(f"unknown op {kind!r}")
        fs = op.get("fragment_size")
        if isinstance(fs, int) and not isinstance(fs, bool) and fs > 0:
            conn.fragment_size = fs
        if kind == "fragment":
            whole = conn.receive_fragment(op)
            if whole is not None:
                await self.receive(conn, whole)
            return
        if kind == "auth":
            return
        await getattr(self, "_op_" + kind)(conn, op)

    async def _op_set_level(self, conn: Connection, op: dict[str, Any]) -> None:
        level = op.get("level")
        if level not in STATUS_LEVELS:
            raise ProtocolError(
                f"set_level: 'level' must be one of {list(STATUS_LEVELS)}, got {level!r}"
            )
        conn.status_level = STATUS_LEVELS[level]

    async def _op_subscribe(self, conn: Connection, op: dict[str, Any]) -> None:
        spelling = _req_str(op, "topic")
        name = normalise_name(spelling)
        type_raw = op.get("type")
        type_norm = None
        if type_raw is not None:
            type_norm = normalise_type(type_raw)
        self._check_items(conn, sum(len(g.subs) for g in conn.groups.values()), "subscribe")
        compression = op.get("compression") or "none"
        if compression not in COMPRESSION_RANK:
            raise ProtocolError(f"subscribe: unknown compression {compression!r}")
        if compression in ("cbor", "cbor-raw"):
            compression = "none"  # JSON text frames: roslib decodes them whatever it asked for
        sub = Subscription(
            sid=_sid(op, name),
            spelling=spelling,
            type=type_norm,
            throttle_ms=_opt_int(op, "throttle_rate", 0),
            queue_length=_opt_int(op, "queue_length", 0),
            compression=compression,
            dialect=conn.dialect if conn.dialect_forced else type_dialect(type_raw, conn.dialect),
        )
        t = self._client_topic(conn, name)
        if type_norm and t.type and t.type != type_norm:
            raise ProtocolError(f"subscribe {spelling}: topic has type {t.type}, not {type_raw}")
        if t.type is None and type_norm:
            t.type = type_norm
        g = conn.groups.get(name)
        if g is None:
            g = conn.groups[name] = SubGroup(conn, t)
            t.groups[conn.key] = g
            g.task = asyncio.get_running_loop().create_task(g.run())
        g.add(sub)
        if t.latched and t.last is not None:
            g.offer(t.last, immediate=True)

    async def _op_unsubscribe(self, conn: Connection, op: dict[str, Any]) -> None:
        name = normalise_name(_req_str(op, "topic"))
        g = conn.groups.get(name)
        if g is None:
            return
        if op.get("id") is None:
            g.subs.clear()
            g.order.clear()
        else:
            g.remove(_sid(op, name))
        if not g.subs:
            conn.groups.pop(name, None)
            g.topic.groups.pop(conn.key, None)
            g.close()
            self._forget_if_unused(name)

    async def _op_advertise(self, conn: Connection, op: dict[str, Any]) -> None:
        spelling = _req_str(op, "topic")
        name = normalise_name(spelling)
        type_norm = normalise_type(_req_str(op, "type"))
        if not conn.can_write:
            raise AuthError(f"advertise {spelling}: refused, this connection has no valid token")
        self._check_items(conn, sum(len(a) for a in conn.adverts.values()), "advertise")
        t = self._client_topic(conn, name)
        if t.type and t.type != type_norm:
            raise ProtocolError(f"advertise {spelling}: topic has type {t.type}, not {op['type']}")
        t.type = type_norm
        if _opt_bool(op, "latch"):
            t.latched = True
        conn.adverts.setdefault(name, {})[str(_id(op))] = type_norm
        t.advertisers.add(conn.key)

    async def _op_unadvertise(self, conn: Connection, op: dict[str, Any]) -> None:
        name = normalise_name(_req_str(op, "topic"))
        ads = conn.adverts.get(name)
        if ads is None:
            return
        if op.get("id") is None:
            ads.clear()
        else:
            ads.pop(str(_id(op)), None)
        if not ads:
            conn.adverts.pop(name, None)
            t = self.topics.get(name)
            if t is not None:
                t.advertisers.discard(conn.key)
            self._forget_if_unused(name)

    async def _op_publish(self, conn: Connection, op: dict[str, Any]) -> None:
        spelling = _req_str(op, "topic")
        name = normalise_name(spelling)
        msg = op.get("msg", {})
        if msg is None:
            msg = {}
        if not isinstance(msg, dict):
            raise ProtocolError(f"publish {spelling}: 'msg' must be an object")
        t = self.topics.get(name)
        if t is None or t.type is None:
            raise ProtocolError(f"publish {spelling}: unknown topic type (advertise it first)")
        if t.server_owned:
            raise ProtocolError(f"publish {spelling}: the server publishes this topic")
        if not conn.can_write:
            raise AuthError(f"publish {spelling}: refused, this connection has no valid token")
        if _opt_bool(op, "latch"):
            t.latched = True
        if t.handler is not None:
            out = await t.handler(conn, msg)
            if out is not None:
                self.publish(name, out)
            return
        if not self.relay_unknown:
            raise ProtocolError(f"publish {spelling}: topic not handled by this server")
        self.publish(name, TopicMessage.from_json(_fill_header(t.type, msg)))

    async def _op_advertise_service(self, conn: Connection, op: dict[str, Any]) -> None:
        spelling = _req_str(op, "service")
        name = normalise_name(spelling, "service")
        type_norm = normalise_type(_req_str(op, "type"))
        if not conn.can_write:
            raise AuthError(f"advertise_service {spelling}: refused, no valid token")
        if name not in conn.services:
            self._check_items(conn, len(conn.services), "advertise_service")
        cur = self.services.get(name)
        if cur is not None and cur.handler is not None:
            raise ProtocolError(f"advertise_service {spelling}: the server provides this service")
        if cur is not None and cur.provider is not None and cur.provider is not conn:
            for rid, p in list(self._pending.items()):
                if (
                    p.provider is cur.provider
                    and normalise_name(p.service_spelling, "service") == name
                ):
                    await self._finish_call(rid, False, f"service {spelling} re-advertised")
        self.services[name] = _Service(name, type_norm, provider=conn)
        conn.services.add(name)

    async def _op_unadvertise_service(self, conn: Connection, op: dict[str, Any]) -> None:
        spelling = _req_str(op, "service")
        name = normalise_name(spelling, "service")
        s = self.services.get(name)
        if s is None or s.provider is not conn:
            return
        del self.services[name]
        conn.services.discard(name)
        for rid, p in list(self._pending.items()):
            if p.provider is conn and normalise_name(p.service_spelling, "service") == name:
                await self._finish_call(rid, False, f"service {spelling} was unadvertised")

    async def _op_call_service(self, conn: Connection, op: dict[str, Any]) -> None:
        spelling = _req_str(op, "service")
        call_id = _id(op)
        target = spelling
        if call_id is None and "#" in spelling:
            target, call_id = spelling.split("#", 1)
        name = normalise_name(target, "service")
        args = op.get("args")
        reply: dict[str, Any] = {"op": "service_response", "service": spelling}
        if call_id is not None:
            reply["id"] = call_id

        async def fail(msg: str) -> None:
            await conn.send_json({**reply, "values": msg, "result": False})

        s = self.services.get(name)
        if s is None:
            await fail(f"Service {target} does not exist")
            return
        if not conn.can_write and not s.read_only:
            await fail(f"Service {target}: refused, this connection has no valid token")
            return
        if s.handler is not None:
            try:
                ok, values = await s.handler(conn, args)
            except (AugmapError, ValueError) as e:
                await fail(str(e))
                return
            except asyncio.CancelledError:
                raise
            except Exception as e:  # a fault in the server: reported, never kills the socket
                log.exception("service %s failed", name)
                await fail(f"{type(e).__name__}: {e}")
                return
            await conn.send_json({**reply, "values": values, "result": bool(ok)})
            return
        provider = s.provider
        assert provider is not None
        if conn.pending_calls >= self.max_items_per_connection:
            await fail(f"Service {target}: this connection has too many calls waiting")
            return
        rid = f"service_request:{name}:{next(self._req_n)}"
        pending = _PendingCall(conn, call_id, spelling, provider)
        self._pending[rid] = pending
        conn.pending_calls += 1
        timeout = op.get("timeout")
        if isinstance(timeout, int | float) and not isinstance(timeout, bool) and timeout > 0:
            loop = asyncio.get_running_loop()
            pending.timer = loop.call_later(
                float(timeout),
                lambda: loop.create_task(
                    self._finish_call(rid, False, f"Service {target} timed out after {timeout} s")
                ),
            )
        fwd: dict[str, Any] = {"op": "call_service", "id": rid, "service": s.name}
        if args is not None:
            fwd["args"] = args
        await provider.send_json(fwd)

    async def _op_service_response(self, conn: Connection, op: dict[str, Any]) -> None:
        _req_str(op, "service")
        rid = _id(op)
        p = self._pending.get(str(rid)) if rid is not None else None
        if p is None or p.provider is not conn:
            raise ProtocolError(f"service_response: no pending call with id {rid!r}")
        result = op.get("result")
        if not isinstance(result, bool):
            raise ProtocolError(f"service_response: 'result' must be a boolean, got {result!r}")
        values = op.get("values")
        if values is None:
            values = {} if result else "service call failed"
        await self._finish_call(str(rid), result, values)

    async def _finish_call(self, rid: str, result: bool, values: Any) -> None:
        p = self._pending.pop(rid, None)
        if p is None:
            return
        p.caller.pending_calls -= 1
        if p.timer:
            p.timer.cancel()
        reply: dict[str, Any] = {
            "op": "service_response",
            "service": p.service_spelling,
            "values": values,
            "result": result,
        }
        if p.call_id is not None:
            reply["id"] = p.call_id
        await p.caller.send_json(reply)


def _safe_id(op: dict[str, Any] | None) -> Any:
    if not op:
        return None
    v = op.get("id")
    return v if isinstance(v, str | int) and not isinstance(v, bool) else None


def _fill_header(type_norm: str, msg: dict[str, Any]) -> dict[str, Any]:
    """Fill a relayed message's header stamp ("now") for the stamped types the server knows."""
    if type_norm == STRING:
        return msg
    if "header" in msg or type_norm == POSE_STAMPED or type_norm.endswith("Stamped"):
        h = parse_header(msg.get("header"), "msg.header")
        return {
            **msg,
            "header": {
                "stamp": {
                    "sec": math.floor(h.stamp),
                    "nanosec": round((h.stamp % 1) * 1e9) % 1_000_000_000,
                },
                "frame_id": h.frame_id,
            },
        }
    return msg


async def serve_websocket(
    hub: RosbridgeHub, websocket: WebSocket, dialect: Dialect | None, can_write: bool
) -> None:
    """Run one Starlette websocket as a rosbridge connection until it closes."""
    await websocket.accept()

    async def close(code: int, reason: str) -> None:
        await websocket.close(code=code, reason=reason)

    peer = f"{websocket.client.host}:{websocket.client.port}" if websocket.client else "?"
    conn = Connection(
        hub,
        websocket.send_text,
        close,
        dialect or hub.default_dialect,
        can_write=can_write,
        peer=peer,
        dialect_forced=dialect is not None,
    )
    hub.connect(conn)
    try:
        while not conn.closed:
            m = await websocket.receive()
            if m["type"] == "websocket.disconnect":
                break
            data = m.get("text")
            if data is None:
                data = m.get("bytes")
            if data is not None:
                await hub.receive(conn, data)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        await hub.disconnect(conn)
