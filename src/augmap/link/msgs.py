"""ROS 2 messages of the robot link: one rosbags typestore, CDR in and out, type names and hashes.

The typestore is rosbags' Jazzy store plus the two types rosbags does not ship, registered from
their ``.msg`` text: ``map_msgs/msg/OccupancyGridUpdate`` (what nav2's costmap publishes on
``*_updates``) and ``nav2_msgs/msg/CostmapFilterInfo`` (what nav2's keep-out filter reads). CDR
(little-endian, with the 4-byte encapsulation header) is rosbags' own serialiser; the same bytes
are what ``rmw_zenoh`` and ``zenoh-bridge-ros2dds`` carry.

Builders turn augmap values into CDR (``occupancy_grid``, ``occupancy_grid_update``,
``pose_stamped``, ``tf_message``, ``string``, ``costmap_filter_info``); parsers turn CDR into
augmap values (``parse_scan``, ``parse_odometry``, ``parse_tf``, ``parse_occupancy_grid``) and
raise :class:`InputError` naming the topic and field, never a rosbags exception.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import Pose2, quat_to_yaw, yaw_to_quat
from augmap.grid.spec import GridSpec
from augmap.link.typehash import type_hash
from augmap.typing import I8Array

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
OCCUPANCY_GRID_UPDATE = "map_msgs/msg/OccupancyGridUpdate"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
STRING = "std_msgs/msg/String"
COSTMAP_FILTER_INFO = "nav2_msgs/msg/CostmapFilterInfo"

#: message definitions rosbags' stores lack (text as in map_msgs and nav2_msgs)
EXTRA_MSGS = {
    OCCUPANCY_GRID_UPDATE: (
        "std_msgs/Header header\nint32 x\nint32 y\nuint32 width\nuint32 height\nint8[] data\n"
    ),
    COSTMAP_FILTER_INFO: (
        "std_msgs/Header header\n"
        "# 0: keepout/lanes filter, 1: speed limit in % of maximum speed, "
        "2: speed limit in m/s\n"
        "uint8 type\n"
        "string filter_mask_topic\n"
        "# filter space value = base + multiplier * OccupancyGrid value\n"
        "float32 base\n"
        "float32 multiplier\n"
    ),
}


@functools.lru_cache(maxsize=1)
def typestore() -> Any:
    """rosbags' ROS 2 Jazzy typestore with :data:`EXTRA_MSGS` registered (built once)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for name, text in EXTRA_MSGS.items():
        if name not in store.fielddefs:
            store.register(get_types_from_msg(text, name))
    return store


def canonical_type(name: str) -> str:
    """``nav_msgs/OccupancyGrid`` (or the ``/msg/`` form) -> ``nav_msgs/msg/OccupancyGrid``."""
    parts = name.strip("/").split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3:
        return name.strip("/")
    raise InputError(f"not a ROS message type name: {name!r}")


def dds_type_name(name: str) -> str:
    """rmw_zenoh's DDS type name: ``std_msgs/msg/String`` -> ``std_msgs::msg::dds_::String_``."""
    pkg, kind, typ = canonical_type(name).split("/")
    return f"{pkg}::{kind}::dds_::{typ}_"


@functools.lru_cache(maxsize=256)
def rihs01(name: str) -> str:
    """RIHS01 type hash of a message type known to :func:`typestore`."""
    return type_hash(typestore().fielddefs, canonical_type(name))


def serialize(msg: Any, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, canonical_type(msgtype)))


def deserialize(data: bytes | bytearray | memoryview, msgtype: str, topic: str = "?") -> Any:
    """CDR -> rosbags message; InputError names the topic and type on malformed bytes."""
    t = canonical_type(msgtype)
    try:
        return typestore().deserialize_cdr(bytes(data), t)
    except Exception as e:  # rosbags raises struct/index/its own errors on bad bytes
        raise InputError(f"{topic}: malformed {t} CDR message ({len(data)} bytes): {e}") from None


# -- small pieces -------------------------------------------------------------------------------
def _cls(name: str) -> Any:
    return typestore().types[name]


def time_msg(t: float) -> Any:
    sec = math.floor(t)
    nsec = round((t - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return _cls("builtin_interfaces/msg/Time")(sec=int(sec), nanosec=int(nsec))


def stamp_seconds(stamp: Any) -> float:
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


def header(frame_id: str, stamp: float) -> Any:
    return _cls("std_msgs/msg/Header")(stamp=time_msg(stamp), frame_id=frame_id)


def _pose(x: float, y: float, yaw: float, z: float = 0.0) -> Any:
    q = yaw_to_quat(yaw)
    return _cls("geometry_msgs/msg/Pose")(
        position=_cls("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=float(z)),
        orientation=_cls("geometry_msgs/msg/Quaternion")(
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )


# -- builders -----------------------------------------------------------------------------------
def occupancy_grid(data: npt.ArrayLike, spec: GridSpec, stamp: float) -> bytes:
    """nav_msgs/OccupancyGrid CDR of an ``[iy, ix]`` int8 layer on ``spec``."""
    a = np.ascontiguousarray(np.asarray(data, dtype=np.int8))
    if a.shape != spec.shape:
        raise ValueError(f"grid data shape {a.shape} does not match spec {spec.shape}")
    info = _cls("nav_msgs/msg/MapMetaData")(
        map_load_time=time_msg(stamp),
        resolution=float(spec.resolution),
        width=int(spec.width),
        height=int(spec.height),
        origin=_pose(spec.origin[0], spec.origin[1], spec.origin[2]),
    )
    msg = _cls(OCCUPANCY_GRID)(header=header(spec.frame_id, stamp), info=info, data=a.reshape(-1))
    return serialize(msg, OCCUPANCY_GRID)


def occupancy_grid_update(
    data: npt.ArrayLike, x: int, y: int, frame_id: str, stamp: float
) -> bytes:
    """map_msgs/OccupancyGridUpdate CDR: an ``(h, w)`` window whose lower corner is cell (x, y)."""
    a = np.ascontiguousarray(np.asarray(data, dtype=np.int8))
    msg = _cls(OCCUPANCY_GRID_UPDATE)(
        header=header(frame_id, stamp),
        x=int(x),
        y=int(y),
        width=int(a.shape[1]),
        height=int(a.shape[0]),
        data=a.reshape(-1),
    )
    return serialize(msg, OCCUPANCY_GRID_UPDATE)


def pose_stamped(pose: Pose2, frame_id: str, stamp: float, z: float = 0.0) -> bytes:
    msg = _cls(POSE_STAMPED)(
        header=header(frame_id, stamp), pose=_pose(pose.x, pose.y, pose.yaw, z)
    )
    return serialize(msg, POSE_STAMPED)


def tf_message(transforms: list[tuple[str, str, Pose2, float]]) -> bytes:
    """tf2_msgs/TFMessage CDR of ``(parent, child, pose of child in parent, stamp)`` items."""
    items = []
    for parent, child, p, stamp in transforms:
        q = yaw_to_quat(p.yaw)
        items.append(
            _cls("geometry_msgs/msg/TransformStamped")(
                header=header(parent, stamp),
                child_frame_id=child,
                transform=_cls("geometry_msgs/msg/Transform")(
                    translation=_cls("geometry_msgs/msg/Vector3")(x=p.x, y=p.y, z=0.0),
                    rotation=_cls("geometry_msgs/msg/Quaternion")(
                        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
                    ),
                ),
            )
        )
    return serialize(_cls(TF_MESSAGE)(transforms=items), TF_MESSAGE)


def string(text: str) -> bytes:
    return serialize(_cls(STRING)(data=text), STRING)


def costmap_filter_info(
    mask_topic: str,
    frame_id: str,
    stamp: float,
    filter_type: int = 0,
    base: float = 0.0,
    multiplier: float = 1.0,
) -> bytes:
    """nav2_msgs/CostmapFilterInfo CDR (type 0 = keep-out, mask values 0..100 used as is)."""
    msg = _cls(COSTMAP_FILTER_INFO)(
        header=header(frame_id, stamp),
        type=int(filter_type),
        filter_mask_topic=mask_topic,
        base=float(base),
        multiplier=float(multiplier),
    )
    return serialize(msg, COSTMAP_FILTER_INFO)


# -- parsers ------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Scan:
    """A LaserScan as the link uses it (stamp in seconds, ranges as float32)."""

    stamp: float
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: npt.NDArray[np.float32]
    stamp_text: str


@dataclass(frozen=True, slots=True)
class Transform:
    """One stamped 2D transform: ``child`` in ``parent``."""

    stamp: float
    parent: str
    child: str
    pose: Pose2


def _frame(s: str) -> str:
    return str(s).lstrip("/")


def _finite(v: float, topic: str, field: str) -> float:
    f = float(v)
    if not math.isfinite(f):
        raise InputError(f"{topic}: field '{field}' must be finite, got {f}")
    return f


def _quat_yaw(q: Any, topic: str, field: str) -> float:
    vals = [_finite(getattr(q, k), topic, f"{field}.{k}") for k in ("x", "y", "z", "w")]
    if sum(v * v for v in vals) < 1e-12:
        raise InputError(f"{topic}: field '{field}' is a zero quaternion")
    return quat_to_yaw(tuple(vals))


def parse_scan(data: bytes | memoryview, topic: str = "/scan") -> Scan:
    m = deserialize(data, LASER_SCAN, topic)
    n = len(m.ranges)
    if n == 0:
        raise InputError(f"{topic}: field 'ranges' is empty")
    inc = _finite(m.angle_increment, topic, "angle_increment")
    if inc == 0.0 and n > 1:
        raise InputError(f"{topic}: field 'angle_increment' is 0 with {n} beams")
    sec, nsec = int(m.header.stamp.sec), int(m.header.stamp.nanosec)
    return Scan(
        stamp=sec + nsec * 1e-9,
        frame_id=_frame(m.header.frame_id),
        angle_min=_finite(m.angle_min, topic, "angle_min"),
        angle_increment=inc,
        range_min=_finite(m.range_min, topic, "range_min"),
        range_max=float(m.range_max) if m.range_max > 0 else math.inf,
        ranges=np.asarray(m.ranges, dtype=np.float32).copy(),
        stamp_text=f"{sec}.{nsec // 1000:06d}",
    )


def parse_odometry(data: bytes | memoryview, topic: str = "/odom") -> Transform:
    m = deserialize(data, ODOMETRY, topic)
    p = m.pose.pose
    pose = Pose2(
        _finite(p.position.x, topic, "pose.pose.position.x"),
        _finite(p.position.y, topic, "pose.pose.position.y"),
        _quat_yaw(p.orientation, topic, "pose.pose.orientation"),
    )
    return Transform(
        stamp_seconds(m.header.stamp), _frame(m.header.frame_id), _frame(m.child_frame_id), pose
    )


def parse_tf(data: bytes | memoryview, topic: str = "/tf") -> list[Transform]:
    m = deserialize(data, TF_MESSAGE, topic)
    out = []
    for i, t in enumerate(m.transforms):
        tr = t.transform
        f = f"transforms[{i}].transform"
        out.append(
            Transform(
                stamp_seconds(t.header.stamp),
                _frame(t.header.frame_id),
                _frame(t.child_frame_id),
                Pose2(
                    _finite(tr.translation.x, topic, f"{f}.translation.x"),
                    _finite(tr.translation.y, topic, f"{f}.translation.y"),
                    _quat_yaw(tr.rotation, topic, f"{f}.rotation"),
                ),
            )
        )
    return out


def parse_occupancy_grid(
    data: bytes | memoryview, topic: str = "/map", max_cells: int = 64_000_000
) -> tuple[GridSpec, I8Array, float]:
    """(spec, ``[iy, ix]`` int8 data, stamp) of an OccupancyGrid; checks sizes and values."""
    m = deserialize(data, OCCUPANCY_GRID, topic)
    w, h = int(m.info.width), int(m.info.height)
    if w * h > max_cells:
        raise InputError(f"{topic}: {w} x {h} cells exceed the limit of {max_cells}")
    if len(m.data) != w * h:
        raise InputError(f"{topic}: field 'data' has {len(m.data)} cells, width*height = {w * h}")
    o = m.info.origin
    res = _finite(m.info.resolution, topic, "info.resolution")
    if res <= 0:
        raise InputError(f"{topic}: field 'info.resolution' must be > 0, got {res}")
    spec = GridSpec(
        float(str(np.float32(res))),  # the float32 resolution's shortest decimal
        w,
        h,
        (
            _finite(o.position.x, topic, "info.origin.position.x"),
            _finite(o.position.y, topic, "info.origin.position.y"),
            _quat_yaw(o.orientation, topic, "info.origin.orientation") if w * h else 0.0,
        ),
        _frame(m.header.frame_id) or "map",
    )
    arr = np.asarray(m.data, dtype=np.int8).reshape(h, w).copy()
    bad = (arr < -1) | (arr > 100)
    if bad.any():
        iy, ix = np.argwhere(bad)[0]
        raise InputError(
            f"{topic}: field 'data' cell ({ix}, {iy}) is {int(arr[iy, ix])}, expected -1..100"
        )
    return spec, arr, stamp_seconds(m.header.stamp)
