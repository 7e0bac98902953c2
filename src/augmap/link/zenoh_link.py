"""The robot link over Zenoh: sessions, ROS 2 key formats, latched topics, rmw_zenoh liveliness.

Two key formats, chosen with ``keys``:

``bridge``
    what ``zenoh-bridge-ros2dds`` routes: the topic name without its leading slash (``scan``,
    ``tf``, ``augmented_map``), CDR payload.
``rmw_zenoh``
    what ROS 2's Zenoh middleware uses (see rmw_zenoh's ``docs/design.md``):
    ``<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>``, and every publisher and
    subscriber declares the graph liveliness token
    ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<MP|MS>/%/%/<node>/<%topic>/<type>/<hash>/<qos>``
    (plus the node's ``NN`` token), so that ``ros2 topic list`` / ``ros2 topic info`` on the
    robot see augmap's publishers and subscriptions. Each sample carries rmw_zenoh's attachment
    (sequence number, source time in ns, 16-byte publisher GID). Subscriptions match any type
    hash (``*``), so a Humble robot (``TypeHashNotSupported``) is heard as well; publishers
    use the RIHS01 hash, or ``TypeHashNotSupported`` with ``type_hash="none"``.

Latched topics (the maps, the filter info: ROS 2 ``TRANSIENT_LOCAL``) are advanced publishers
with a one-sample cache and publisher detection, which rmw_zenoh's transient-local subscribers
query; a plain queryable on the same key answers ``get`` with the last value for any other
client. Latched subscriptions are advanced subscribers that detect late publishers, so a map
published before augmap started still arrives.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from augmap.errors import InputError
from augmap.link.msgs import canonical_type, dds_type_name, rihs01

KEY_FORMATS = ("bridge", "rmw_zenoh")
MODES = ("peer", "client")
TYPE_HASH_NOT_SUPPORTED = "TypeHashNotSupported"
_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/[^\s]+$")
_TOPIC_RE = re.compile(r"^/?[A-Za-z_~][A-Za-z0-9_/]*$")

# rmw QoS enum values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST = 1


@dataclass(frozen=True)
class ZenohOptions:
    """How the link joins the Zenoh network and names ROS topics on it.

    Attributes:
        mode: ``peer`` (default) or ``client`` (through a router given in ``connect``).
        connect: endpoints to connect to, e.g. ``tcp/192.168.1.10:7447``.
        listen: endpoints to listen on.
        keys: ``bridge`` or ``rmw_zenoh`` (see the module doc).
        domain_id: ROS_DOMAIN_ID for ``rmw_zenoh`` keys.
        node_name: the ROS node name augmap appears as.
        multicast: multicast scouting; None = on only when no endpoint is given.
        type_hash: ``rihs01`` or ``none`` (publish ``TypeHashNotSupported``, as Humble does).
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    keys: str = "bridge"
    domain_id: int = 0
    node_name: str = "augmap"
    multicast: bool | None = None
    type_hash: str = "rihs01"

    def check(self) -> None:
        if self.mode not in MODES:
            raise InputError(f"--zenoh mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.keys not in KEY_FORMATS:
            raise InputError(
                f"--ros-keys must be one of {', '.join(KEY_FORMATS)}, got {self.keys!r}"
            )
        if not 0 <= int(self.domain_id) <= 232:
            raise InputError(f"--domain-id must be in 0..232, got {self.domain_id}")
        for opt, eps in (("--zenoh-connect", self.connect), ("--zenoh-listen", self.listen)):
            for e in eps:
                if not _ENDPOINT_RE.match(e):
                    raise InputError(f"{opt}: not a Zenoh endpoint (like tcp/10.0.0.5:7447): {e!r}")
        if self.mode == "client" and not self.connect:
            raise InputError("Zenoh client mode needs a router: give --zenoh-connect ENDPOINT")
        if self.type_hash not in ("rihs01", "none"):
            raise InputError(f"type_hash must be rihs01 or none, got {self.type_hash!r}")
        if not re.match(r"^[A-Za-z][A-Za-z0-9_]*$", self.node_name):
            raise InputError(f"node name must be a ROS name, got {self.node_name!r}")

    def config_json(self) -> str:
        multicast = self.multicast
        if multicast is None:
            multicast = not (self.connect or self.listen)
        cfg: dict[str, Any] = {
            "mode": self.mode,
            "scouting": {"multicast": {"enabled": bool(multicast)}},
        }
        if self.connect:
            cfg["connect"] = {"endpoints": list(self.connect)}
        if self.listen:
            cfg["listen"] = {"endpoints": list(self.listen)}
        return json.dumps(cfg)


def check_topic(topic: str) -> str:
    """``/scan`` (a leading slash is added); InputError on names ROS does not allow."""
    if not isinstance(topic, str) or not _TOPIC_RE.match(topic) or "//" in topic:
        raise InputError(f"not a ROS topic name: {topic!r}")
    return "/" + topic.strip("/")


def mangle(name: str) -> str:
    """rmw_zenoh's liveliness mangling: every ``/`` becomes ``%``."""
    return name.replace("/", "%")


def topic_key(
    topic: str, msgtype: str, keys: str, domain_id: int = 0, type_hash: str | None = None
) -> str:
    """The Zenoh key of a ROS topic in one of :data:`KEY_FORMATS`.

    ``type_hash`` (rmw_zenoh only): None = the type's RIHS01 hash, ``*`` to match any.
    """
    t = check_topic(topic).strip("/")
    if keys == "bridge":
        return t
    if keys != "rmw_zenoh":
        raise InputError(f"--ros-keys must be one of {', '.join(KEY_FORMATS)}, got {keys!r}")
    h = rihs01(msgtype) if type_hash is None else type_hash
    return f"{int(domain_id)}/{t}/{dds_type_name(msgtype)}/{h}"


def qos_keyexpr(latched: bool, depth: int, reliable: bool = True) -> str:
    """rmw_zenoh's compact QoS ``reliability:durability:history,depth:deadline:lifespan:liveliness``
    (reliability, durability, history and depth always written)."""
    rel = RELIABLE if reliable else BEST_EFFORT
    dur = TRANSIENT_LOCAL if latched else VOLATILE
    return f"{rel}:{dur}:{KEEP_LAST},{int(depth)}:,:,:,,"


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's sample attachment: int64 sequence, int64 source time (ns), GID length + GID."""
    if len(gid) != 16:
        raise ValueError("a GID has 16 bytes")
    return struct.pack("<qqB", seq, stamp_ns, 16) + gid


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source time ns, GID) of an rmw_zenoh attachment."""
    if len(data) < 17:
        raise InputError(f"rmw_zenoh attachment: {len(data)} bytes, expected 33")
    seq, ts, n = struct.unpack_from("<qqB", data)
    gid = bytes(data[17 : 17 + n])
    if n != 16 or len(gid) != 16:
        raise InputError(f"rmw_zenoh attachment: GID of {n} bytes, expected 16")
    return seq, ts, gid


@dataclass
class LinkStats:
    """Counters of one link (read from any thread)."""

    published: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    bytes_out: int = 0
    bytes_in: int = 0
    callback_errors: int = 0


class Publisher:
    """One topic's Zenoh publisher (thread-safe ``put``)."""

    def __init__(
        self,
        link: ZenohLink,
        topic: str,
        msgtype: str,
        key: str,
        latched: bool,
        token: str | None,
    ) -> None:
        import zenoh
        import zenoh.ext as ze

        self.link, self.topic, self.msgtype, self.key, self.latched = (
            link,
            topic,
            msgtype,
            key,
            latched,
        )
        self.token_key = token
        s = link.session
        self._lock = threading.Lock()
        self._last: bytes | None = None
        self._seq = 0
        self._gid = hashlib.sha256((token or key).encode()).digest()[:16]
        enc = zenoh.Encoding.APPLICATION_CDR
        if latched:
            self._pub: Any = ze.declare_advanced_publisher(
                s,
                key,
                encoding=enc,
                congestion_control=zenoh.CongestionControl.BLOCK,
                cache=ze.CacheConfig(max_samples=1),
                publisher_detection=True,
                sample_miss_detection=ze.MissDetectionConfig(heartbeat=1.0),  # type: ignore[call-arg]
            )
            self._queryable: Any = s.declare_queryable(key, self._answer, complete=True)
        else:
            self._pub = s.declare_publisher(
                key, encoding=enc, congestion_control=zenoh.CongestionControl.DROP
            )
            self._queryable = None
        self._token = s.liveliness().declare_token(token) if token else None

    def _answer(self, query: Any) -> None:
        last = self._last
        if last is not None:
            query.reply(self.key, last, encoding=None)

    def put(self, payload: bytes) -> None:
        with self._lock:
            self._seq += 1
            att = None
            if self.link.options.keys == "rmw_zenoh":
                att = attachment(self._seq, time.time_ns(), self._gid)
            if self.latched:
                self._last = payload
            self._pub.put(payload, attachment=att)
        st = self.link.stats
        st.published[self.topic] = st.published.get(self.topic, 0) + 1
        st.bytes_out += len(payload)

    def matching(self) -> bool:
        """Whether a subscriber matches (latched publishers: always, their cache waits)."""
        if self.latched:
            return True
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:
            return True

    @property
    def last(self) -> bytes | None:
        return self._last

    def close(self) -> None:
        for h in (self._token, self._queryable, self._pub):
            if h is not None:
                with contextlib.suppress(Exception):  # the session may already be closed
                    h.undeclare()


Callback = Callable[[str, bytes], None]


class ZenohLink:
    """A Zenoh session that speaks ROS 2 topics in one key format.

    ``advertise(topic, type, latched)`` -> :class:`Publisher`; ``subscribe(topic, type,
    callback, latched)`` calls ``callback(topic, cdr_bytes)`` on a Zenoh thread (keep it short:
    the ingest only queues the bytes); exceptions in callbacks are counted, never raised.
    """

    def __init__(self, options: ZenohOptions) -> None:
        import zenoh

        options.check()
        self.options = options
        try:
            self.session = zenoh.open(zenoh.Config.from_json5(options.config_json()))
        except Exception as e:  # zenoh raises ZError on unusable endpoints
            raise InputError(
                f"cannot open the Zenoh session ({options.config_json()}): {e}"
            ) from None
        self.zid = str(self.session.zid())
        self.stats = LinkStats()
        self._entities = 0
        self._publishers: dict[str, Publisher] = {}
        self._subs: list[Any] = []
        self._tokens: list[Any] = []
        self._closed = False
        if options.keys == "rmw_zenoh":
            self._tokens.append(self.session.liveliness().declare_token(self._node_token()))

    # -- rmw_zenoh graph tokens --
    def _node_token(self) -> str:
        o = self.options
        return f"@ros2_lv/{o.domain_id}/{self.zid}/0/0/NN/%/%/{o.node_name}"

    def entity_token(
        self, kind: str, topic: str, msgtype: str, type_hash: str, latched: bool, depth: int
    ) -> str:
        o = self.options
        self._entities += 1
        return (
            f"@ros2_lv/{o.domain_id}/{self.zid}/0/{self._entities + 10}/{kind}/%/%/{o.node_name}/"
            f"{mangle(check_topic(topic))}/{dds_type_name(msgtype)}/{type_hash}/"
            f"{qos_keyexpr(latched, depth)}"
        )

    def _hash(self, msgtype: str) -> str:
        return rihs01(msgtype) if self.options.type_hash == "rihs01" else TYPE_HASH_NOT_SUPPORTED

    # -- topics --
    def key(self, topic: str, msgtype: str, subscribe: bool = False) -> str:
        o = self.options
        h = "*" if subscribe else self._hash(msgtype)
        return topic_key(topic, msgtype, o.keys, o.domain_id, h if o.keys == "rmw_zenoh" else None)

    def advertise(self, topic: str, msgtype: str, latched: bool = False) -> Publisher:
        topic = check_topic(topic)
        msgtype = canonical_type(msgtype)
        if topic in self._publishers:
            return self._publishers[topic]
        token = None
        if self.options.keys == "rmw_zenoh":
            token = self.entity_token(
                "MP", topic, msgtype, self._hash(msgtype), latched, 1 if latched else 10
            )
        pub = Publisher(self, topic, msgtype, self.key(topic, msgtype), latched, token)
        self._publishers[topic] = pub
        return pub

    def subscribe(
        self, topic: str, msgtype: str, callback: Callback, latched: bool = False
    ) -> None:
        import zenoh.ext as ze

        topic = check_topic(topic)
        msgtype = canonical_type(msgtype)
        key = self.key(topic, msgtype, subscribe=True)
        stats = self.stats

        def on_sample(sample: Any) -> None:
            try:
                data = sample.payload.to_bytes()
                stats.received[topic] = stats.received.get(topic, 0) + 1
                stats.bytes_in += len(data)
                callback(topic, data)
            except Exception:
                stats.callback_errors += 1

        if latched:
            sub: Any = ze.declare_advanced_subscriber(
                self.session,
                key,
                on_sample,
                history=ze.HistoryConfig(detect_late_publishers=True, max_samples=1),
                recovery=ze.RecoveryConfig(heartbeat=True),  # type: ignore[call-arg]
                subscriber_detection=True,
            )
        else:
            sub = self.session.declare_subscriber(key, on_sample)
        self._subs.append(sub)
        if self.options.keys == "rmw_zenoh":
            tok = self.entity_token(
                "MS", topic, msgtype, self._hash(msgtype), latched, 1 if latched else 10
            )
            self._tokens.append(self.session.liveliness().declare_token(tok))

    def publishers(self) -> Sequence[Publisher]:
        return list(self._publishers.values())

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for p in self._publishers.values():
            p.close()
        for h in self._subs + self._tokens:
            with contextlib.suppress(Exception):
                h.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()

    def __enter__(self) -> ZenohLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
