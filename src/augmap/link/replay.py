"""``augmap replay``: a ROS 1 or ROS 2 bag's topics published live, in bag time scaled by a rate.

ROS 2 bags (rosbag2 sqlite3/mcap folders) already hold CDR; ROS 1 messages are converted to CDR
by rosbags (``ros1_to_cdr``) with the message definitions stored in the bag. Each message goes out
when ``t0 + (stamp - first stamp) / rate`` comes (bag receive time, not header stamps), so the
robot link sees the same interleaving of scans, odometry and TF as the robot produced; latched
topics (``/tf_static``, maps) are published latched.

Transports: Zenoh (``bridge`` or ``rmw_zenoh`` keys, as ``augmap serve --zenoh`` expects) or a
rosbridge server (``--rosbridge ws://HOST:PORT``: advertise + publish in rosbridge v2 JSON).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from augmap.errors import InputError

LATCHED_TOPICS = ("/tf_static", "/map")


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    stamp_ns: int
    cdr: bytes
    latched: bool


def _is_ros2(path: Path) -> bool:
    return path.is_dir() or path.suffix in (".db3", ".mcap")


def bag_messages(path: str | Path, topics: set[str] | None = None) -> Iterator[BagMessage]:
    """Every message of the bag (topics filtered) as CDR, in bag order."""
    from rosbags.highlevel import AnyReader

    from augmap.link.msgs import typestore

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such bag")
    bag = (
        p.parent
        if p.suffix in (".db3", ".mcap") and p.parent.joinpath("metadata.yaml").is_file()
        else p
    )
    store = typestore()
    ros1 = not _is_ros2(p)
    try:
        with AnyReader([bag], default_typestore=None if ros1 else store) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            if not conns:
                have = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
                raise InputError(f"{p}: none of the topics asked for (the bag has {have})")
            for conn, stamp, raw in reader.messages(connections=conns):
                if ros1:  # the bag's ROS 1 definitions in, ROS 2 layout (no Header.seq) out
                    cdr = bytes(
                        store.serialize_cdr(reader.deserialize(raw, conn.msgtype), conn.msgtype)
                    )
                else:
                    cdr = bytes(raw)
                latched = (
                    conn.topic in LATCHED_TOPICS
                    or bool(getattr(conn.ext, "latching", 0))
                    or "transient_local" in str(getattr(conn.ext, "offered_qos_profiles", ""))
                )
                yield BagMessage(conn.topic, conn.msgtype, int(stamp), cdr, latched)
    except InputError:
        raise
    except Exception as e:  # rosbags' own errors on unreadable bags
        raise InputError(f"{p}: cannot read bag: {e}") from None


def bag_topics(path: str | Path, topics: set[str] | None = None) -> list[tuple[str, str]]:
    """(topic, message type) of the bag's connections (filtered)."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such bag")
    try:
        with AnyReader([_bag_dir(p)]) as reader:
            return sorted(
                {
                    (c.topic, c.msgtype)
                    for c in reader.connections
                    if topics is None or c.topic in topics
                }
            )
    except Exception as e:
        raise InputError(f"{p}: cannot read bag: {e}") from None


def _bag_dir(p: Path) -> Path:
    if p.suffix in (".db3", ".mcap") and p.parent.joinpath("metadata.yaml").is_file():
        return p.parent
    return p


class Sender:
    """Where replayed messages go: ``advertise(topic, type, latched)`` -> ``put(cdr)``."""

    def advertise(self, topic: str, msgtype: str, latched: bool) -> Callable[[bytes], None]:
        raise NotImplementedError

    def wait_subscribers(self, topics: list[tuple[str, str]], timeout: float) -> list[str]:
        """Wait until every topic has a subscriber; the topics still unmatched at timeout."""
        return []

    def close(self) -> None:
        pass


class ZenohSender(Sender):
    def __init__(self, link: Any) -> None:
        self.link = link

    def advertise(self, topic: str, msgtype: str, latched: bool) -> Callable[[bytes], None]:
        return self.link.advertise(topic, msgtype, latched=latched).put  # type: ignore[no-any-return]

    def wait_subscribers(self, topics: list[tuple[str, str]], timeout: float) -> list[str]:
        pubs = [self.link.advertise(t, m, latched=t in LATCHED_TOPICS) for t, m in topics]
        end = time.monotonic() + timeout
        while True:
            missing = [p.topic for p in pubs if not p.matching()]
            if not missing or time.monotonic() >= end:
                return missing
            time.sleep(0.05)

    def close(self) -> None:
        self.link.close()


@dataclass
class ReplayStats:
    messages: int = 0
    per_topic: dict[str, int] | None = None
    wall_s: float = 0.0
    bag_s: float = 0.0
    max_lag_s: float = 0.0


def replay(
    messages: Iterator[BagMessage],
    sender: Sender,
    rate: float = 1.0,
    progress: Callable[[int, float], None] | None = None,
    start_delay: float = 0.0,
) -> ReplayStats:
    """Publish ``messages`` at ``rate`` times bag speed (``rate <= 0``: as fast as possible)."""
    pubs: dict[str, Callable[[bytes], None]] = {}
    st = ReplayStats(per_topic={})
    assert st.per_topic is not None
    if start_delay > 0:
        time.sleep(start_delay)
    t0 = time.monotonic()
    first: int | None = None
    last = 0
    for m in messages:
        if m.topic not in pubs:
            pubs[m.topic] = sender.advertise(m.topic, m.msgtype, m.latched)
        if first is None:
            first = m.stamp_ns
        last = m.stamp_ns
        if rate > 0:
            due = t0 + (m.stamp_ns - first) * 1e-9 / rate
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            else:
                st.max_lag_s = max(st.max_lag_s, -wait)
        pubs[m.topic](m.cdr)
        st.messages += 1
        st.per_topic[m.topic] = st.per_topic.get(m.topic, 0) + 1
        if progress is not None:
            progress(st.messages, (m.stamp_ns - first) * 1e-9)
    st.wall_s = time.monotonic() - t0
    st.bag_s = (last - first) * 1e-9 if first is not None else 0.0
    return st
