"""ROS messages as the rosbridge v2 protocol writes them in JSON, for ROS 1 and ROS 2 clients.

The encodings follow rosbridge_library's ``message_conversion`` (see the project's rosbridge
notes): ROS 1 time is ``{secs, nsecs}`` and ``std_msgs/Header`` carries ``seq``; ROS 2 time is
``{sec, nanosec}`` without ``seq``. ``int8[]`` arrays (``OccupancyGrid.data``) are JSON lists,
never base64; NaN and infinities become ``null``; output is ASCII-escaped JSON, which ROS# needs.
On input both time spellings are accepted, ints are accepted for float fields, missing fields take
their defaults and a header without a stamp gets "now".

Message text is built once per dialect and shared by every subscriber: large arrays are rendered
with vectorised numpy (no Python loop per cell).
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import quat_to_yaw, yaw_to_quat
from augmap.grid.spec import GridSpec
from augmap.typing import I8Array

Dialect = Literal["ros1", "ros2"]
DIALECTS: tuple[str, ...] = ("ros1", "ros2")

OCCUPANCY_GRID = "nav_msgs/OccupancyGrid"
OCCUPANCY_GRID_UPDATE = "map_msgs/OccupancyGridUpdate"
POSE_STAMPED = "geometry_msgs/PoseStamped"
STRING = "std_msgs/String"
TRIGGER = "std_srvs/Trigger"
COSTMAP_FILTER_INFO = "nav2_msgs/CostmapFilterInfo"

#: Largest grid accepted from a client (cells); a 4000 x 4000 map at 5 cm is 200 m x 200 m.
MAX_GRID_CELLS = 16_000_000

_TYPE_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/(?:(msg|srv|action)/)?[A-Za-z][A-Za-z0-9_]*$")
_NAME_RE = re.compile(r"^[A-Za-z0-9_/~#.\-]+$")


# -- names and types --
def normalise_type(type_str: str) -> str:
    """``nav_msgs/msg/OccupancyGrid`` and ``nav_msgs/OccupancyGrid`` -> ``nav_msgs/OccupancyGrid``.

    Raises:
        InputError: the string is not a ROS type name.
    """
    if not isinstance(type_str, str) or not _TYPE_RE.match(type_str):
        raise InputError(f"field 'type': not a ROS type name: {type_str!r}")
    parts = type_str.split("/")
    return f"{parts[0]}/{parts[-1]}"


def ros2_type(type_norm: str, kind: str = "msg") -> str:
    """The ROS 2 spelling of a normalised type: ``pkg/Type`` -> ``pkg/msg/Type``."""
    pkg, name = type_norm.split("/")
    return f"{pkg}/{kind}/{name}"


def type_dialect(type_str: str | None, default: Dialect) -> Dialect:
    """The dialect a subscriber's type string asks for: ROS 2 if it names ``/msg/`` or ``/srv/``."""
    if type_str and ("/msg/" in type_str or "/srv/" in type_str):
        return "ros2"
    return default


def normalise_name(name: str, field: str = "topic") -> str:
    """``map``, ``/map`` and ``/map/`` are the same topic (or service): ``/map``.

    Raises:
        InputError: empty, too long, or characters ROS does not allow in names.
    """
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"field '{field}': expected a non-empty name, got {name!r}")
    if len(name) > 256 or not _NAME_RE.match(name):
        raise InputError(f"field '{field}': not a valid ROS name: {name[:80]!r}")
    n = "/" + name.strip("/")
    return re.sub(r"/+", "/", n)


# -- JSON --
def sanitize(obj: Any) -> Any:
    """NaN and infinities -> None, recursively (rosbridge sends them as ``null``)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [sanitize(v) for v in obj]
    return obj


def dumps(obj: Any) -> str:
    """Compact ASCII-escaped JSON, NaN/Inf written as ``null``."""
    try:
        return json.dumps(obj, ensure_ascii=True, allow_nan=False, separators=(",", ":"))
    except ValueError:
        return json.dumps(sanitize(obj), ensure_ascii=True, allow_nan=False, separators=(",", ":"))


def _int_tokens(lo: int, hi: int) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
    width = max(len(str(lo)), len(str(hi))) + 1
    table = np.zeros((hi - lo + 1, width), dtype=np.uint8)
    mask = np.zeros((hi - lo + 1, width), dtype=np.bool_)
    for i, v in enumerate(range(lo, hi + 1)):
        tok = (str(v) + ",").encode("ascii")
        table[i, : len(tok)] = np.frombuffer(tok, dtype=np.uint8)
        mask[i, : len(tok)] = True
    return table, mask


_I8_TABLE, _I8_MASK = _int_tokens(-128, 127)
_U8_TABLE, _U8_MASK = _int_tokens(0, 255)


def int_list_json(values: npt.ArrayLike) -> str:
    """A JSON list of the ints of an int8 or uint8 array, row-major, built without a Python loop.

    Args:
        values: any-shaped int8 or uint8 array (flattened in C order).
    """
    a = np.ascontiguousarray(values).reshape(-1)
    if a.size == 0:
        return "[]"
    if a.dtype == np.int8:
        idx = a.astype(np.int16) + 128
        table, mask = _I8_TABLE, _I8_MASK
    elif a.dtype == np.uint8:
        idx = a.astype(np.int16)
        table, mask = _U8_TABLE, _U8_MASK
    else:
        raise TypeError(f"int_list_json: int8 or uint8 expected, got {a.dtype}")
    flat = table[idx].reshape(-1)[mask[idx].reshape(-1)]
    return "[" + flat[:-1].tobytes().decode("ascii") + "]"


# -- time and header --
def encode_time(t: float, dialect: Dialect) -> dict[str, int]:
    """Seconds since the epoch -> ``{sec, nanosec}`` (ROS 2) or ``{secs, nsecs}`` (ROS 1)."""
    sec = math.floor(t)
    nsec = min(999_999_999, round((t - sec) * 1e9))
    if dialect == "ros1":
        return {"secs": int(sec), "nsecs": int(nsec)}
    return {"sec": int(sec), "nanosec": int(nsec)}


def _number(v: Any, field: str, integer: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(f"field '{field}': expected a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise InputError(f"field '{field}': expected a finite number, got {v!r}")
    if integer and float(v) != int(v):
        raise InputError(f"field '{field}': expected an integer, got {v!r}")
    return float(v)


def parse_time(obj: Any, field: str, now: float | None = None) -> float:
    """``{sec, nanosec}``, ``{secs, nsecs}`` or ``"now"`` -> seconds since the epoch."""
    if obj == "now" or obj is None:
        return time.time() if now is None else now
    if not isinstance(obj, dict):
        raise InputError(f"field '{field}': expected a time object, got {obj!r}")
    unknown = set(obj) - {"sec", "nanosec", "secs", "nsecs"}
    if unknown:
        raise InputError(f"field '{field}': unknown time fields {sorted(unknown)}")
    sec = obj.get("sec", obj.get("secs", 0))
    nsec = obj.get("nanosec", obj.get("nsecs", 0))
    return _number(sec, f"{field}.sec", True) + _number(nsec, f"{field}.nanosec", True) * 1e-9


def encode_header(frame_id: str, stamp: float, dialect: Dialect, seq: int = 0) -> dict[str, Any]:
    """A ``std_msgs/Header`` in ``dialect`` (ROS 1 has ``seq``)."""
    h: dict[str, Any] = {"stamp": encode_time(stamp, dialect), "frame_id": frame_id}
    if dialect == "ros1":
        return {"seq": int(seq) & 0xFFFFFFFF, **h}
    return h


@dataclass(frozen=True, slots=True)
class Header:
    """A parsed ``std_msgs/Header``: frame and stamp (UNIX s)."""

    frame_id: str
    stamp: float


def parse_header(obj: Any, field: str = "msg.header", default_frame: str = "") -> Header:
    """A header object (either dialect) -> Header; absent header or stamp means "now"."""
    now = time.time()
    if obj is None:
        return Header(default_frame, now)
    if not isinstance(obj, dict):
        raise InputError(f"field '{field}': expected an object, got {obj!r}")
    unknown = set(obj) - {"seq", "stamp", "frame_id"}
    if unknown:
        raise InputError(f"field '{field}': unknown fields {sorted(unknown)}")
    frame = obj.get("frame_id", default_frame)
    if not isinstance(frame, str):
        raise InputError(f"field '{field}.frame_id': expected a string, got {frame!r}")
    stamp = obj.get("stamp")
    t = now if stamp is None else parse_time(stamp, f"{field}.stamp", now)
    if t == 0.0:
        t = now
    return Header(frame or default_frame, t)


def _check_fields(obj: Any, field: str, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise InputError(f"field '{field}': expected an object, got {type(obj).__name__}")
    unknown = set(obj) - allowed
    if unknown:
        raise InputError(f"field '{field}': unknown fields {sorted(unknown)}")
    return obj


# -- geometry --
@dataclass(frozen=True, slots=True)
class PoseStamped:
    """A geometry_msgs/PoseStamped: position (m) and orientation quaternion (x, y, z, w)."""

    frame_id: str
    stamp: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]

    @property
    def yaw(self) -> float:
        """Heading (rad) of the orientation."""
        return quat_to_yaw(self.orientation)

    @staticmethod
    def planar(
        x: float,
        y: float,
        yaw: float,
        frame_id: str = "map",
        stamp: float | None = None,
        z: float = 0.0,
    ) -> PoseStamped:
        """A pose on the ground plane from x, y (m) and yaw (rad), stamped now by default."""
        q = yaw_to_quat(yaw)
        return PoseStamped(
            frame_id,
            time.time() if stamp is None else stamp,
            (x, y, z),
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        )


def encode_pose(
    position: tuple[float, float, float], orientation: tuple[float, float, float, float]
) -> dict[str, Any]:
    """A ``geometry_msgs/Pose`` as JSON."""
    x, y, z = position
    qx, qy, qz, qw = orientation
    return {
        "position": {"x": float(x), "y": float(y), "z": float(z)},
        "orientation": {"x": float(qx), "y": float(qy), "z": float(qz), "w": float(qw)},
    }


def encode_pose_stamped(p: PoseStamped, dialect: Dialect, seq: int = 0) -> dict[str, Any]:
    """A ``geometry_msgs/PoseStamped`` as JSON in ``dialect``."""
    return {
        "header": encode_header(p.frame_id, p.stamp, dialect, seq),
        "pose": encode_pose(p.position, p.orientation),
    }


def _parse_vector(
    obj: Any, field: str, keys: tuple[str, ...], default: tuple[float, ...]
) -> tuple[float, ...]:
    if obj is None:
        return default
    d = _check_fields(obj, field, set(keys))
    return tuple(_number(d.get(k, dv), f"{field}.{k}") for k, dv in zip(keys, default, strict=True))


def parse_pose(
    obj: Any, field: str
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Position and unit quaternion of a ``geometry_msgs/Pose`` JSON object; names ``field``."""
    d = _check_fields(obj if obj is not None else {}, field, {"position", "orientation"})
    pos = _parse_vector(d.get("position"), f"{field}.position", ("x", "y", "z"), (0.0, 0.0, 0.0))
    q = _parse_vector(
        d.get("orientation"), f"{field}.orientation", ("x", "y", "z", "w"), (0.0, 0.0, 0.0, 1.0)
    )
    n = math.sqrt(sum(v * v for v in q))
    if n < 1e-9:
        raise InputError(f"field '{field}.orientation': zero quaternion {list(q)}")
    qn = tuple(v / n for v in q)
    return (pos[0], pos[1], pos[2]), (qn[0], qn[1], qn[2], qn[3])


def parse_pose_stamped(msg: Any, field: str = "msg", default_frame: str = "map") -> PoseStamped:
    """geometry_msgs/PoseStamped JSON (either dialect) -> PoseStamped; header filled if absent."""
    d = _check_fields(msg, field, {"header", "pose"})
    h = parse_header(d.get("header"), f"{field}.header", default_frame)
    pos, q = parse_pose(d.get("pose"), f"{field}.pose")
    return PoseStamped(h.frame_id, h.stamp, pos, q)


# -- strings --
def parse_string(msg: Any, field: str = "msg") -> str:
    """The text of a ``std_msgs/String`` JSON object; InputError names ``field``."""
    d = _check_fields(msg, field, {"data"})
    s = d.get("data", "")
    if not isinstance(s, str):
        raise InputError(f"field '{field}.data': expected a string, got {type(s).__name__}")
    return s


def string_msg_json(s: str) -> str:
    """A ``std_msgs/String`` as JSON text."""
    return dumps({"data": s})


# -- occupancy grids --
def _origin_pose(spec: GridSpec) -> dict[str, Any]:
    q = yaw_to_quat(spec.origin[2])
    return encode_pose(
        (spec.origin[0], spec.origin[1], 0.0), (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
    )


def occupancy_grid_json(
    data: npt.ArrayLike,
    spec: GridSpec,
    stamp: float,
    dialect: Dialect,
    seq: int = 0,
    load_time: float | None = None,
) -> str:
    """nav_msgs/OccupancyGrid JSON text.

    Args:
        data: (height, width) int8 [iy, ix], row 0 at the origin: -1 unknown, 0..100.
        spec: the grid's geometry (resolution m/cell, origin pose, frame_id).
        stamp: header time, seconds since the epoch.
        dialect: "ros1" (secs/nsecs, seq) or "ros2" (sec/nanosec).
        seq: the ROS 1 header sequence number (the session version).
        load_time: ``info.map_load_time`` (defaults to ``stamp``).
    """
    a = np.asarray(data)
    if a.shape != spec.shape:
        raise ValueError(f"grid data shape {a.shape} does not match spec {spec.shape}")
    head = {
        "header": encode_header(spec.frame_id, stamp, dialect, seq),
        "info": {
            "map_load_time": encode_time(stamp if load_time is None else load_time, dialect),
            "resolution": float(spec.resolution),
            "width": int(spec.width),
            "height": int(spec.height),
            "origin": _origin_pose(spec),
        },
    }
    text = dumps(head)
    return text[:-1] + ',"data":' + int_list_json(a.astype(np.int8, copy=False)) + "}"


def occupancy_grid_update_json(
    data: npt.ArrayLike, x: int, y: int, frame_id: str, stamp: float, dialect: Dialect, seq: int = 0
) -> str:
    """map_msgs/OccupancyGridUpdate JSON (what nav2 publishes on ``costmap_updates``).

    Args:
        data: (h, w) int8 window of the grid whose lower corner is cell (x, y).
    """
    a = np.asarray(data)
    head = {
        "header": encode_header(frame_id, stamp, dialect, seq),
        "x": int(x),
        "y": int(y),
        "width": int(a.shape[1]),
        "height": int(a.shape[0]),
    }
    return dumps(head)[:-1] + ',"data":' + int_list_json(a.astype(np.int8, copy=False)) + "}"


@dataclass(frozen=True)
class OccupancyGridMsg:
    """A parsed ``nav_msgs/OccupancyGrid``: its grid, int8 data ``[iy, ix]`` and stamp."""

    spec: GridSpec
    data: I8Array
    stamp: float


def _int_array(v: Any, field: str, n: int) -> I8Array:
    if not isinstance(v, list):
        raise InputError(f"field '{field}': expected a list of int8 values, got {type(v).__name__}")
    if len(v) != n:
        raise InputError(f"field '{field}': expected width*height = {n} values, got {len(v)}")
    try:
        arr = np.asarray(v)
    except (ValueError, TypeError) as e:
        raise InputError(f"field '{field}': not a flat list of numbers ({e})") from None
    if arr.size and arr.dtype.kind not in "iu":
        if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            bad = next((x for x in v if isinstance(x, bool) or not isinstance(x, int)), None)
            raise InputError(f"field '{field}': expected integers in -1..100, got {bad!r}")
    if arr.size and (int(arr.min()) < -128 or int(arr.max()) > 127):
        i = int(np.argmax((arr < -128) | (arr > 127)))
        raise InputError(f"field '{field}[{i}]': {int(arr[i])} is outside int8")
    return arr.astype(np.int8)


def parse_occupancy_grid(
    msg: Any, field: str = "msg", default_frame: str = "map"
) -> OccupancyGridMsg:
    """nav_msgs/OccupancyGrid JSON (either dialect) -> spec + (height, width) int8 data.

    Raises:
        InputError: naming the field, e.g. ``msg.info.width`` or ``msg.data``.
    """
    d = _check_fields(msg, field, {"header", "info", "data"})
    h = parse_header(d.get("header"), f"{field}.header", default_frame)
    info = _check_fields(
        d.get("info"), f"{field}.info", {"map_load_time", "resolution", "width", "height", "origin"}
    )
    res = _number(info.get("resolution"), f"{field}.info.resolution")
    if res <= 0:
        raise InputError(f"field '{field}.info.resolution': must be > 0, got {res}")
    w = _number(info.get("width", 0), f"{field}.info.width", True)
    hh = _number(info.get("height", 0), f"{field}.info.height", True)
    if w < 0 or hh < 0 or w * hh > MAX_GRID_CELLS:
        raise InputError(
            f"field '{field}.info': size {int(w)} x {int(hh)} is outside 0..{MAX_GRID_CELLS} cells"
        )
    pos, q = parse_pose(info.get("origin"), f"{field}.info.origin")
    yaw = quat_to_yaw(q)
    spec = GridSpec(res, int(w), int(hh), (pos[0], pos[1], yaw), h.frame_id or default_frame)
    data = _int_array(d.get("data", []), f"{field}.data", spec.width * spec.height)
    return OccupancyGridMsg(spec, data.reshape(spec.shape), h.stamp)


# -- generic conversion between dialects --
def convert_dialect(obj: Any, dialect: Dialect) -> Any:
    """Rewrite the times and headers inside any message to ``dialect``.

    Used for messages of types this module does not know (relayed between clients): a dict whose
    keys are exactly a time's (``sec/nanosec`` or ``secs/nsecs``) is a time; a dict with ``stamp``
    and ``frame_id`` is a header (``seq`` added for ROS 1, removed for ROS 2).
    """
    if isinstance(obj, list):
        return [convert_dialect(v, dialect) for v in obj]
    if not isinstance(obj, dict):
        return obj
    keys = set(obj)
    if (keys and keys <= {"sec", "nanosec"}) or (keys and keys <= {"secs", "nsecs"}):
        s = obj.get("sec", obj.get("secs", 0))
        n = obj.get("nanosec", obj.get("nsecs", 0))
        return {"secs": s, "nsecs": n} if dialect == "ros1" else {"sec": s, "nanosec": n}
    out = {k: convert_dialect(v, dialect) for k, v in obj.items()}
    if "stamp" in keys and "frame_id" in keys and keys <= {"seq", "stamp", "frame_id"}:
        if dialect == "ros1":
            out = {"seq": obj.get("seq", 0), **{k: v for k, v in out.items() if k != "seq"}}
        else:
            out.pop("seq", None)
    return out
