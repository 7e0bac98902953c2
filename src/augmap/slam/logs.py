"""CARMEN log reader: laser scans with their odometry, in file order.

Supported messages (plain, ``.gz`` or ``.bz2`` files):

* ``FLASER`` / ``RLASER``: ``n r1..rn laser_x laser_y laser_theta odom_x odom_y odom_theta
  ipc_timestamp hostname logger_timestamp``; the beams span 180 degrees starting at -90 degrees
  (1 degree for 180 beams, 0.5 degree for 360/361 beams), as the SICK LMS logs of the
  Freiburg/Radish benchmark were recorded.
* ``ROBOTLASER1`` / ``ROBOTLASER2``: ``laser_type start_angle fov angular_resolution max_range
  accuracy remission_mode n r1..rn m e1..em laser_x laser_y laser_theta robot_x robot_y robot_theta
  tv rv forward_safety side_safety turn_axis ipc_timestamp hostname logger_timestamp``; the start
  angle and resolution are taken per line (they change within the hospital log).
* ``ODOM x y theta tv rv accel ...`` and ``PARAM name value ...`` are kept as side records.

A scan's timestamp is its ``ipc_timestamp``; the original token is kept verbatim in
``timestamp_text`` because the benchmark's relations refer to it at microsecond precision. The
file order is the physical order: timestamps of real logs run backwards and collide, so nothing here
sorts or interpolates by time.

Range semantics: readings ``>= range_max`` are no-returns (the SICK sentinel, 81.83 or 81.91 on
the benchmark logs, 50.0 on ACES); FLASER lines carry no maximum range, so the reader takes the
log's ``PARAM`` value if there is one, else the most frequent saturated reading of the file.
"""

from __future__ import annotations

import bz2
import gzip
import io
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, overload

import numpy as np
import numpy.typing as npt

from augmap import limits
from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.streams import CorruptStreamError, compression_of, iter_lines, sniff_binary
from augmap.typing import F32Array

LASER_MESSAGES = ("FLASER", "RLASER", "ROBOTLASER1", "ROBOTLASER2")
DEFAULT_MESSAGES = ("FLASER", "ROBOTLASER1")


@dataclass(frozen=True, eq=False)
class ScanRecord:
    """One planar laser scan with the robot's odometry at that instant.

    Attributes:
        timestamp: seconds (the log's ipc_timestamp, or the message stamp of a bag).
        timestamp_text: the timestamp exactly as written in the log (all its decimals).
        ranges: (n,) float32 ranges in metres; NaN/inf/<= range_min/>= range_max are invalid.
        angle_min: angle of the first beam in the laser frame (rad).
        angle_increment: angle between beams (rad, signed).
        range_min: readings at or below it are invalid (m).
        range_max: readings at or above it are no-returns (m).
        odom: robot pose from odometry (odom frame), or None when the log has none.
        laser_offset: the laser's pose in the robot frame.
        index: position of the scan among the log's scans (0-based, file order).
        line: 1-based line number in the file (0 for bag messages).
        source: message type (FLASER, ROBOTLASER1, sensor_msgs/LaserScan, ...).
    """

    timestamp: float
    timestamp_text: str
    ranges: F32Array
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    odom: Pose2 | None
    laser_offset: Pose2 = field(default_factory=Pose2)
    index: int = 0
    line: int = 0
    source: str = "FLASER"

    @property
    def n_beams(self) -> int:
        """Beams in the scan."""
        return int(self.ranges.shape[0])

    def angles(self) -> npt.NDArray[np.float64]:
        """Beam angles in the laser frame (rad)."""
        return self.angle_min + self.angle_increment * np.arange(self.n_beams, dtype=np.float64)

    @property
    def laser_pose(self) -> Pose2 | None:
        """The laser's pose in the odometry frame, when there is odometry."""
        return None if self.odom is None else self.odom @ self.laser_offset


@dataclass(frozen=True, slots=True)
class OdomRecord:
    """An ``ODOM`` line: robot pose and velocities."""

    timestamp: float
    timestamp_text: str
    pose: Pose2
    tv: float
    rv: float
    line: int


@dataclass
class CarmenLog:
    """The scans of a log (iterable, indexable) plus its odometry, parameters and bad lines.

    ``stopped`` says where and why reading ended before the end of the file (a damaged or
    truncated stream read with ``skip_bad_lines``); None when the whole file was read.
    """

    path: Path
    scans: list[ScanRecord]
    odometry: list[OdomRecord]
    params: dict[str, str]
    bad_lines: list[tuple[int, str]]
    has_odometry: bool
    stopped: str | None = None  # why reading ended early (skip_bad_lines on a damaged stream)

    def __len__(self) -> int:
        return len(self.scans)

    def __iter__(self) -> Iterator[ScanRecord]:
        return iter(self.scans)

    @overload
    def __getitem__(self, i: int) -> ScanRecord: ...
    @overload
    def __getitem__(self, i: slice) -> list[ScanRecord]: ...
    def __getitem__(self, i: int | slice) -> ScanRecord | list[ScanRecord]:
        return self.scans[i]

    @property
    def duration(self) -> float:
        """Log duration in seconds (last minus first scan timestamp; 0 for < 2 scans)."""
        if len(self.scans) < 2:
            return 0.0
        ts = np.array([s.timestamp for s in self.scans])
        return float(ts.max() - ts.min())


def open_text(path: str | Path) -> IO[str]:
    """Open a text file, decompressing gzip or bzip2 by their magic bytes (whole-file reads;
    prefer :func:`iter_lines`, whose errors name the byte where a stream is damaged)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    kind = compression_of(p)
    if kind == ".gz":
        return io.TextIOWrapper(gzip.open(p, "rb"), encoding="utf-8", errors="replace")
    if kind == ".bz2":
        return io.TextIOWrapper(bz2.open(p, "rb"), encoding="utf-8", errors="replace")
    return open(p, encoding="utf-8", errors="replace")


class _BadLineError(Exception):
    """A malformed log line; the message is a sentence about the line (no file or number)."""


MAX_BEAMS = 100_000  # readings of one scan line
MAX_ABS_STAMP = 1e12  # seconds; beyond 30,000 years from the epoch is not a log's clock


def _field(tok: list[str], i: int, name: str) -> str:
    if i >= len(tok):
        raise _BadLineError(
            f"the {tok[0]} line ends after {len(tok)} fields, before its {name} field"
        )
    return tok[i]


def _num(tok: list[str], i: int, name: str) -> float:
    t = _field(tok, i, name)
    try:
        v = float(t)
    except ValueError:
        raise _BadLineError(f"{tok[0]} field {name} is {t!r}, not a number") from None
    if not math.isfinite(v):
        raise _BadLineError(f"{tok[0]} field {name} is {t!r}, not a finite number")
    return v


def _coord(tok: list[str], i: int, name: str, lim: float) -> float:
    v = _num(tok, i, name)
    if abs(v) > lim:
        raise _BadLineError(
            f"{tok[0]} field {name} is {tok[i]} m, beyond +-{lim:g} m (max_coordinate_m; "
            f"{limits.how_to_raise('max_coordinate_m')})"
        )
    return v


def _angle(tok: list[str], i: int, name: str, bound: float = 2 * math.pi) -> float:
    v = _num(tok, i, name)
    if abs(v) > bound + 1e-9:
        raise _BadLineError(
            f"{tok[0]} field {name} is {tok[i]}, not an angle in radians within +-{bound:.4g}"
        )
    return v


def _pose(tok: list[str], i: int, names: tuple[str, str, str], lim: float) -> Pose2:
    """x, y (within +-lim metres) and a finite heading."""
    return Pose2(
        _coord(tok, i, names[0], lim), _coord(tok, i + 1, names[1], lim), _num(tok, i + 2, names[2])
    )


def _count(tok: list[str], i: int, name: str, limit: int = MAX_BEAMS) -> int:
    t = _field(tok, i, name)
    try:
        n = int(t)
    except ValueError:
        raise _BadLineError(f"{tok[0]} field {name} is {t!r}, not a whole number") from None
    if n < 0 or n > limit:
        raise _BadLineError(
            f"{tok[0]} field {name} is {t}; it must be a whole number from 0 to {limit:,}"
        )
    return n


def _ranges(tok: list[str], start: int, n: int) -> F32Array:
    if start + n > len(tok):
        raise _BadLineError(
            f"the {tok[0]} line ends after {max(0, len(tok) - start)} range readings; its "
            f"reading count says {n}"
        )
    try:
        with np.errstate(over="ignore"):  # beyond float32: +-inf, a no-return like the sentinel
            r = np.array(tok[start : start + n], dtype=np.float32)
    except ValueError:
        for k in range(start, start + n):
            try:
                float(tok[k])
            except ValueError:
                raise _BadLineError(
                    f"{tok[0]} range reading {k - start} is {tok[k]!r}, not a number"
                ) from None
        raise
    return r


def _stamp(tok: list[str], i: int) -> tuple[float, str]:
    v = _num(tok, i, "ipc_timestamp")
    if abs(v) > MAX_ABS_STAMP:
        raise _BadLineError(
            f"{tok[0]} field ipc_timestamp is {tok[i]}, not a time in seconds (beyond "
            f"+-{MAX_ABS_STAMP:g} s)"
        )
    return v, tok[i]


def _flaser_angles(n: int) -> tuple[float, float]:
    """(angle_min, increment) of an n-beam FLASER line spanning 180 degrees from -90 degrees."""
    if n <= 1:
        return -math.pi / 2, 0.0
    inc = math.pi / (n - 1) if n % 2 == 1 else math.pi / n
    return -math.pi / 2, inc


@dataclass
class _RawScan:
    stamp: float
    text: str
    ranges: F32Array
    angle_min: float
    angle_inc: float
    range_max: float | None
    laser: Pose2
    robot: Pose2
    line: int
    source: str


def _parse_flaser(tok: list[str], lineno: int, lim: float) -> _RawScan:
    n = _count(tok, 1, "num_readings")
    r = _ranges(tok, 2, n)
    k = 2 + n
    if len(tok) < k + 7:
        raise _BadLineError(
            f"the {tok[0]} line has {len(tok)} fields; with {n} readings it needs {k + 9} "
            "(readings, laser pose, odometry pose, timestamp, host, logger timestamp)"
        )
    laser = _pose(tok, k, ("x", "y", "theta"), lim)
    odom = _pose(tok, k + 3, ("odom_x", "odom_y", "odom_theta"), lim)
    stamp, text = _stamp(tok, k + 6)
    amin, inc = _flaser_angles(n)
    return _RawScan(stamp, text, r, amin, inc, None, laser, odom, lineno, tok[0])


def _parse_robotlaser(tok: list[str], lineno: int, lim: float) -> _RawScan:
    start = _angle(tok, 2, "start_angle")
    _angle(tok, 3, "field_of_view", 4 * math.pi)
    res = _angle(tok, 4, "angular_resolution")
    max_range = _num(tok, 5, "maximum_range")
    n = _count(tok, 8, "num_readings")
    r = _ranges(tok, 9, n)
    m = _count(tok, 9 + n, "num_remissions")
    k = 10 + n + m
    if len(tok) < k + 12:
        raise _BadLineError(
            f"the {tok[0]} line has {len(tok)} fields; with {n} readings and {m} remissions "
            f"it needs {k + 14}"
        )
    laser = _pose(tok, k, ("laser_pose_x", "laser_pose_y", "laser_pose_theta"), lim)
    robot = _pose(tok, k + 3, ("robot_pose_x", "robot_pose_y", "robot_pose_theta"), lim)
    stamp, text = _stamp(tok, k + 11)
    if max_range <= 0:
        raise _BadLineError(f"{tok[0]} field maximum_range is {tok[5]}; it must be > 0 m")
    return _RawScan(stamp, text, r, start, res, max_range, laser, robot, lineno, tok[0])


def _sentinel_range(raws: list[_RawScan]) -> float:
    """The no-return value of a log without a max-range field: its most frequent saturated
    reading."""
    if not raws:
        return math.inf
    allr = np.concatenate([s.ranges for s in raws])
    allr = allr[np.isfinite(allr)]
    if allr.size == 0:
        return math.inf
    top = float(allr.max())
    # The sentinel is written often and identically; a genuine farthest reading is rare.
    vals, counts = np.unique(allr[allr >= 0.9 * top], return_counts=True)
    best = int(np.argmax(counts))
    if counts[best] >= max(3, allr.size // 10000):
        return float(vals[best])
    return top + 1e-3


def _no_scans(p: Path, lines: int, messages: tuple[str, ...]) -> str:
    """Why a file gave no scans, as the user would want to hear it."""
    try:
        with open(p, "rb") as f:
            head = f.read(1024)
    except OSError:
        head = b""
    if not head:
        return f"{p}: the log is empty"
    kind = sniff_binary(head) if not compression_of(p) else None
    if kind is not None:
        return f"{p}: this is {kind}, not a CARMEN log"
    return (
        f"{p}: no laser scans in {lines:,} lines: a CARMEN log has {'/'.join(messages)} lines "
        "(see augmap slam --help)"
    )


def read_carmen(
    path: str | Path,
    skip_bad_lines: bool = False,
    messages: tuple[str, ...] = DEFAULT_MESSAGES,
    range_max: float | None = None,
    range_min: float = 0.0,
) -> CarmenLog:
    """Read the laser scans of a CARMEN log, in file order.

    Args:
        path: the log (plain, .gz or .bz2).
        skip_bad_lines: count malformed lines (``CarmenLog.bad_lines``) instead of raising.
        messages: which laser messages become scans (default FLASER and ROBOTLASER1).
        range_max: no-return threshold for messages without a max-range field (FLASER/RLASER);
            default the log's ``PARAM`` laser max range, else its saturated reading.
        range_min: readings at or below it are invalid.
    Raises:
        InputError: naming the file, line, field and value of the first malformed line (unless
            skip_bad_lines), or when the file holds no laser message at all.
    """
    p = Path(path)
    for m in messages:
        if m not in LASER_MESSAGES:
            raise InputError(
                f"unknown CARMEN laser message {m!r}; known: {', '.join(LASER_MESSAGES)}"
            )
    raws: list[_RawScan] = []
    odometry: list[OdomRecord] = []
    params: dict[str, str] = {}
    bad: list[tuple[int, str]] = []
    stopped: str | None = None
    lim = limits.current()
    max_coord = lim.max_coordinate_m
    lineno = 0
    try:
        for lineno, line in iter_lines(p):
            if line is None:
                msg = (
                    f"{p}:{lineno}: line is longer than {lim.max_line_bytes:,} "
                    "bytes (max_line_bytes), not a log record"
                )
                if not skip_bad_lines:
                    raise InputError(msg)
                bad.append((lineno, msg))
                continue
            tok = line.split()
            if not tok or tok[0].startswith("#"):
                continue
            kind = tok[0]
            try:
                if kind in messages:
                    if kind in ("FLASER", "RLASER"):
                        raws.append(_parse_flaser(tok, lineno, max_coord))
                    else:
                        raws.append(_parse_robotlaser(tok, lineno, max_coord))
                elif kind == "ODOM":
                    pose = _pose(tok, 1, ("x", "y", "theta"), max_coord)
                    tv, rv = _num(tok, 4, "tv"), _num(tok, 5, "rv")
                    stamp, text = _stamp(tok, 7)
                    odometry.append(OdomRecord(stamp, text, pose, tv, rv, lineno))
                elif kind == "PARAM":
                    if len(tok) < 3:
                        raise _BadLineError("the PARAM line needs a name and a value")
                    params[tok[1]] = tok[2]
            except _BadLineError as e:
                msg = f"{p}:{lineno}: {e}"
                if not skip_bad_lines:
                    raise InputError(msg) from None
                bad.append((lineno, msg))
    except CorruptStreamError as e:
        if not skip_bad_lines or not raws:
            raise
        stopped = (
            f"{e}; reading stopped there and the {len(raws):,} scans before it are used "
            "(a line cut by the damage is dropped)"
        )
    if not raws:
        raise InputError(_no_scans(p, lineno, messages))
    if range_max is None:
        for key in (
            "laser_front_laser_max_range",
            "robot_front_laser_max",
            "laser_front_laser_maxrange",
        ):
            if key in params:
                try:
                    range_max = float(params[key])
                except ValueError:
                    range_max = math.nan
                if not (math.isfinite(range_max) and range_max > 0):
                    raise InputError(
                        f"{p}: PARAM {key} is {params[key]!r}, not a positive range in metres"
                    ) from None
                break
    flaser_max = (
        range_max
        if range_max is not None
        else _sentinel_range([s for s in raws if s.range_max is None])
    )

    # The laser offset on the robot: constant on real logs; take the median when lines agree to
    # 1 mm / 0.1 degree (removes the logs' 6-decimal rounding), else keep each line's own.
    offs = np.array([(s.robot.between(s.laser)).as_array() for s in raws])
    med = np.median(offs, axis=0)
    constant = bool(
        np.all(np.abs(offs[:, :2] - med[:2]) < 1e-3)
        and np.all(np.abs(np.angle(np.exp(1j * (offs[:, 2] - med[2])))) < 1.75e-3)
    )
    const_off = Pose2(*med)
    odo = np.array([s.robot.as_array() for s in raws])
    has_odom = bool(np.ptp(odo, axis=0).max() > 0) if len(raws) > 1 else True

    scans: list[ScanRecord] = []
    for i, s in enumerate(raws):
        scans.append(
            ScanRecord(
                timestamp=s.stamp,
                timestamp_text=s.text,
                ranges=s.ranges,
                angle_min=s.angle_min,
                angle_increment=s.angle_inc,
                range_min=range_min,
                range_max=s.range_max if s.range_max is not None else flaser_max,
                odom=s.robot if has_odom else None,
                laser_offset=const_off if constant else Pose2(*offs[i]),
                index=i,
                line=s.line,
                source=s.source,
            )
        )
    return CarmenLog(p, scans, odometry, params, bad, has_odom, stopped)


def valid_mask(scan: ScanRecord) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """(hit, no_return) beam masks: finite returns inside (range_min, range_max), and no-returns.

    NaN, negative and <= range_min readings are neither; +inf and >= range_max are no-returns.
    """
    r = scan.ranges
    with np.errstate(invalid="ignore"):
        hit = np.isfinite(r) & (r > scan.range_min) & (r < scan.range_max)
        nor = (np.isposinf(r) | (r >= scan.range_max)) & ~np.isnan(r)
    return hit, nor
