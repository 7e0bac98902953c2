"""ROS 1 / ROS 2 / MCAP bag reader (``rosbags``): LaserScan with odometry and the laser offset.

* Scans: ``sensor_msgs/LaserScan`` on ``scan_topic`` (default: the only LaserScan topic, else one
  named ``scan``/``/scan``).
* Odometry: ``nav_msgs/Odometry`` on ``odom_topic`` (default: the only Odometry topic), else the
  ``/tf`` chain from ``odom_frame`` to the robot's base frame; the robot pose at each scan is
  interpolated between the bracketing messages by stamp (bags are time-ordered, unlike CARMEN
  logs). Without either, scans carry ``odom=None``.
* Laser offset: ``/tf_static`` (or ``/tf``) chain from the base frame to the scan's
  ``header.frame_id``; identity when the scan is already in the base frame.

A ROS 2 bag is a folder with ``metadata.yaml`` (sqlite3 or mcap storage); a bare ``.mcap`` file is
read through its embedded ``ros2msg`` schemas.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from augmap import limits
from augmap.errors import InputError
from augmap.geometry import Pose2, quat_to_yaw
from augmap.slam.logs import ScanRecord

SCAN_TYPES = ("sensor_msgs/msg/LaserScan", "sensor_msgs/LaserScan")
ODOM_TYPES = ("nav_msgs/msg/Odometry", "nav_msgs/Odometry")
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage", "tf/tfMessage", "tf/msg/tfMessage")
BASE_FRAMES = ("base_link", "base_footprint", "base")


@dataclass
class BagScans:
    """Scans of a bag plus what was used."""

    path: Path
    scans: list[ScanRecord]
    scan_topic: str
    odom_source: str | None
    base_frame: str | None
    topics: dict[str, str] = field(default_factory=dict)


def _stamp(header: Any) -> tuple[float, str]:
    sec = int(getattr(header.stamp, "sec", getattr(header.stamp, "secs", 0)))
    nsec = int(getattr(header.stamp, "nanosec", getattr(header.stamp, "nsecs", 0)))
    return sec + nsec * 1e-9, f"{sec}.{nsec // 1000:06d}"


def _tf_pose(t: Any) -> Pose2:
    tr, q = t.translation, t.rotation
    return Pose2(float(tr.x), float(tr.y), quat_to_yaw((q.x, q.y, q.z, q.w)))


def _messages(path: Path) -> Iterator[tuple[str, str, Any]]:
    """(topic, msgtype, message) in bag order."""
    if path.suffix == ".mcap" and not (path.parent / "metadata.yaml").is_file():
        yield from _mcap_messages(path)
        return
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = path.parent if path.suffix in (".db3", ".mcap") else path
    try:
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            wanted = [
                c for c in reader.connections if c.msgtype in SCAN_TYPES + ODOM_TYPES + TF_TYPES
            ]
            for conn, _t, raw in reader.messages(connections=wanted):
                yield conn.topic, conn.msgtype, reader.deserialize(raw, conn.msgtype)
    except InputError:
        raise
    except Exception as e:  # rosbags raises its own error types per format
        raise InputError(f"{path}: cannot read bag: {_brief(e)}") from None


def _mcap_messages(path: Path) -> Iterator[tuple[str, str, Any]]:
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    known: set[str] = set()
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages():
                if schema is None or schema.name not in SCAN_TYPES + ODOM_TYPES + TF_TYPES:
                    continue
                if schema.name not in known and schema.name not in store.types:
                    if schema.encoding != "ros2msg":
                        continue
                    store.register(get_types_from_msg(schema.data.decode(), schema.name))
                known.add(schema.name)
                yield channel.topic, schema.name, store.deserialize_cdr(message.data, schema.name)
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{path}: cannot read MCAP file: {_brief(e)}") from None


def _brief(e: BaseException, n: int = 240) -> str:
    """An exception as one line of at most ``n`` characters (parsers quote whole headers)."""
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= n else text[: n - 3] + "..."


class _StaticTree:
    """Static transforms parent -> child; resolves chains between two frames."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, Pose2]] = {}

    def add(self, parent: str, child: str, pose: Pose2) -> None:
        self.parent[child.lstrip("/")] = (parent.lstrip("/"), pose)

    def to_root(self, frame: str) -> list[tuple[str, Pose2]]:
        chain = []
        f = frame.lstrip("/")
        seen = set()
        while f in self.parent and f not in seen:
            seen.add(f)
            p, pose = self.parent[f]
            chain.append((p, pose))
            f = p
        return chain

    def lookup(self, target: str, source: str) -> Pose2 | None:
        """Pose of ``source`` in ``target`` (both in the tree), or None."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return Pose2()

        def path(f: str) -> dict[str, Pose2]:
            out = {f: Pose2()}
            acc = Pose2()
            cur = f
            for p, pose in self.to_root(f):
                acc = pose @ acc
                out[p] = acc
                cur = p
            del cur
            return out

        a, b = path(source), path(target)
        for frame, src_in in a.items():
            if frame in b:
                return b[frame].inverse() @ src_in
        return None


MAX_BEAMS = 100_000  # readings of one scan, as for CARMEN logs


def _check_scan(p: Path, topic: str, i: int, msg: Any, t: float) -> None:
    """A LaserScan's geometry is finite and plausible (what SLAM relies on), else InputError
    naming the bag, topic and scan."""
    where = f"{p}: {topic} scan {i}"
    for name in ("angle_min", "angle_increment"):
        v = float(getattr(msg, name))
        if not (math.isfinite(v) and abs(v) <= 2 * math.pi + 1e-9):
            raise InputError(f"{where}: {name} is {v!r}, not an angle in radians within +-2 pi")
    rmin, rmax = float(msg.range_min), float(msg.range_max)
    if math.isnan(rmin) or math.isnan(rmax) or rmin < 0 or math.isinf(rmin):
        raise InputError(f"{where}: range_min {rmin!r} / range_max {rmax!r} are not ranges")
    if len(msg.ranges) > MAX_BEAMS:
        raise InputError(f"{where}: {len(msg.ranges):,} readings, more than {MAX_BEAMS:,}")
    if not math.isfinite(t):
        raise InputError(f"{where}: the header stamp is not a time")


def _finite_pose(p: Path, what: str, pose: Pose2, lim: float) -> Pose2:
    if not (math.isfinite(pose.yaw) and abs(pose.x) <= lim and abs(pose.y) <= lim):
        raise InputError(
            f"{p}: {what}: pose ({pose.x!r}, {pose.y!r}, {pose.yaw!r}) is not finite or lies "
            f"beyond +-{lim:g} m (max_coordinate_m)"
        )
    return pose


def _interp(ts: np.ndarray, poses: list[Pose2], t: float) -> Pose2 | None:
    if not poses:
        return None
    k = int(np.searchsorted(ts, t))
    if k <= 0:
        return poses[0] if ts[0] - t < 0.5 else None
    if k >= len(ts):
        return poses[-1] if t - ts[-1] < 0.5 else None
    a, b = poses[k - 1], poses[k]
    f = (t - ts[k - 1]) / max(ts[k] - ts[k - 1], 1e-12)
    d = a.between(b)
    return a @ Pose2(f * d.x, f * d.y, f * d.yaw)


def read_bag(
    path: str | Path,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    odom_frame: str = "odom",
    base_frame: str | None = None,
) -> BagScans:
    """Read LaserScan messages with odometry and laser offset (see the module doc)."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such bag")
    raw_scans: list[tuple[str, Any]] = []
    odom_msgs: dict[str, list[tuple[float, Pose2, str]]] = {}
    tf_dyn: dict[tuple[str, str], list[tuple[float, Pose2]]] = {}
    static = _StaticTree()
    topics: dict[str, str] = {}
    lim = limits.current().max_coordinate_m
    for topic, mtype, msg in _messages(p):
        topics[topic] = mtype
        if mtype in SCAN_TYPES:
            raw_scans.append((topic, msg))
        elif mtype in ODOM_TYPES:
            t, _ = _stamp(msg.header)
            q = msg.pose.pose.orientation
            pose = Pose2(
                float(msg.pose.pose.position.x),
                float(msg.pose.pose.position.y),
                quat_to_yaw((q.x, q.y, q.z, q.w)),
            )
            pose = _finite_pose(p, f"{topic} message {len(odom_msgs.get(topic, []))}", pose, lim)
            odom_msgs.setdefault(topic, []).append((t, pose, msg.child_frame_id.lstrip("/")))
        else:
            for tr in msg.transforms:
                parent, child = tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")
                pose = _finite_pose(p, f"{topic} {parent}->{child}", _tf_pose(tr.transform), lim)
                if "static" in topic:
                    static.add(parent, child, pose)
                else:
                    t, _ = _stamp(tr.header)
                    tf_dyn.setdefault((parent, child), []).append((t, pose))
    scan_topics = sorted({t for t, _ in raw_scans})
    if not scan_topics:
        raise InputError(
            f"{p}: no sensor_msgs/LaserScan messages (topics: "
            f"{', '.join(f'{k} [{v}]' for k, v in topics.items()) or 'none'})"
        )
    if scan_topic is None:
        named = [t for t in scan_topics if t.strip("/") == "scan"]
        if len(scan_topics) == 1:
            scan_topic = scan_topics[0]
        elif named:
            scan_topic = named[0]
        else:
            raise InputError(
                f"{p}: several LaserScan topics ({', '.join(scan_topics)}); "
                "choose one with --scan-topic"
            )
    elif scan_topic not in scan_topics:
        raise InputError(f"{p}: no LaserScan topic {scan_topic!r} (have {', '.join(scan_topics)})")
    # odometry source
    odom_ts = np.zeros(0)
    odom_poses: list[Pose2] = []
    source: str | None = None
    if odom_topic is not None and odom_topic not in odom_msgs:
        raise InputError(
            f"{p}: no Odometry topic {odom_topic!r} (have {', '.join(odom_msgs) or 'none'})"
        )
    if odom_topic is None and len(odom_msgs) == 1:
        odom_topic = next(iter(odom_msgs))
    if odom_topic is not None:
        msgs = sorted(odom_msgs[odom_topic], key=lambda m: m[0])
        odom_ts = np.array([m[0] for m in msgs])
        odom_poses = [m[1] for m in msgs]
        source = odom_topic
        if base_frame is None and msgs[0][2]:
            base_frame = msgs[0][2]
    else:
        cands = [
            (pa, ch)
            for (pa, ch) in tf_dyn
            if pa == odom_frame.lstrip("/") and (base_frame is None or ch == base_frame)
        ]
        if cands:
            pa, ch = cands[0]
            msgs2 = sorted(tf_dyn[(pa, ch)], key=lambda m: m[0])
            odom_ts = np.array([m[0] for m in msgs2])
            odom_poses = [m[1] for m in msgs2]
            base_frame = ch
            source = f"/tf {pa}->{ch}"
    scans: list[ScanRecord] = []
    for topic, msg in raw_scans:
        if topic != scan_topic:
            continue
        t, text = _stamp(msg.header)
        frame = msg.header.frame_id.lstrip("/")
        off = Pose2()
        if base_frame is not None:
            lk = static.lookup(base_frame, frame)
            if lk is not None:
                off = lk
        else:
            for bf in BASE_FRAMES:
                lk = static.lookup(bf, frame)
                if lk is not None and bf != frame:
                    off = lk
                    break
        _check_scan(p, scan_topic, len(scans), msg, t)
        rmin = float(msg.range_min)
        rmax = float(msg.range_max) if msg.range_max > 0 else math.inf
        scans.append(
            ScanRecord(
                timestamp=t,
                timestamp_text=text,
                ranges=np.asarray(msg.ranges, dtype=np.float32).copy(),
                angle_min=float(msg.angle_min),
                angle_increment=float(msg.angle_increment),
                range_min=rmin,
                range_max=rmax,
                odom=_interp(odom_ts, odom_poses, t) if source else None,
                laser_offset=off,
                index=len(scans),
                line=0,
                source="sensor_msgs/LaserScan",
            )
        )
    return BagScans(p, scans, scan_topic, source, base_frame, topics)
