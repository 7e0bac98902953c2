"""Scan and odometry ingestion: raw messages in, ordered ScanRecords with odometry out.

A live robot's messages arrive on several topics, out of step: a scan often comes before the
odometry that brackets its stamp, transforms arrive late, out of order or not at all. The ingest
keeps every scan in a stamp-ordered buffer until the TF chain ``odom_frame -> base_frame`` can be
evaluated at the scan's stamp (odometry messages are edges of that chain too), then releases scans
in stamp order with the robot's odometry pose and the laser's mounting (``base_frame ->`` the
scan's frame, usually from ``/tf_static``). Nothing is dropped silently; each scan ends in exactly
one counter:

``released``       handed to SLAM with odometry
``no_odometry``    odometry never bracketed it within ``max_wait`` s: released without odometry
                   (SLAM predicts from the last motion), or dropped when ``require_odometry``
``tf_gap``         the odometry stream has a hole longer than the TF buffer's ``max_gap`` around
                   its stamp: released without odometry as above
``late``           older than a scan already released (its place in the trajectory is gone)
``duplicate``      same stamp as a scan already buffered or released
``overflow``       the buffer held ``max_pending`` scans: the oldest was released early (counted)
``malformed``      the message did not parse (the error text is kept in ``errors``)

Everything is thread-safe: messages come from Zenoh or websocket threads, ``pop`` is called by
the SLAM thread.
"""

from __future__ import annotations

import heapq
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.link import msgs
from augmap.link.tf import TfBuffer
from augmap.slam.logs import ScanRecord

COUNTERS = (
    "received",
    "released",
    "no_odometry",
    "tf_gap",
    "late",
    "duplicate",
    "overflow",
    "malformed",
    "odometry",
    "transforms",
)


@dataclass(frozen=True)
class Frames:
    """Frame names of the robot (remappable)."""

    odom: str = "odom"
    base: str = "base_link"
    map: str = "map"


@dataclass(order=True)
class _Pending:
    stamp: float
    seq: int
    scan: msgs.Scan = field(compare=False)
    arrived: float = field(compare=False)  # monotonic time of arrival


@dataclass
class Released:
    """A scan ready for SLAM, with the time it arrived (monotonic) for latency figures."""

    record: ScanRecord
    arrived: float
    odom_ok: bool


class ScanIngest:
    """See the module doc.

    Args:
        frames: robot frame names.
        max_wait: wall seconds a scan may wait for its odometry before it goes without.
        require_odometry: drop scans whose odometry never came instead of releasing them.
        max_pending: scans buffered before the oldest is forced out.
        on_release: called (in the thread that released it) for each released scan; default:
            queue them for :meth:`pop`.
    """

    def __init__(
        self,
        frames: Frames | None = None,
        max_wait: float = 1.0,
        require_odometry: bool = False,
        max_pending: int = 100_000,
        max_gap: float = 1.0,
        on_release: Callable[[Released], None] | None = None,
    ) -> None:
        self.frames = frames or Frames()
        self.tf = TfBuffer(max_gap=max_gap)
        self.max_wait = float(max_wait)
        self.require_odometry = require_odometry
        self.max_pending = int(max_pending)
        self.counts: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.errors: deque[str] = deque(maxlen=20)
        self._lock = threading.RLock()
        self._pending: list[_Pending] = []
        self._stamps: set[float] = set()
        self._seq = 0
        self._last_released = -float("inf")
        self._index = 0
        self._ready: deque[Released] = deque()
        self._cv = threading.Condition(self._lock)
        self._on_release = on_release

    # -- inputs (any thread) --
    def _bad(self, e: InputError) -> None:
        self.counts["malformed"] += 1
        self.errors.append(str(e))

    def add_scan_cdr(self, data: bytes, topic: str = "/scan") -> msgs.Scan | None:
        """Parse and buffer one scan; returns it (None when malformed, counted)."""
        try:
            scan = msgs.parse_scan(data, topic)
        except InputError as e:
            with self._lock:
                self._bad(e)
            return None
        self.add_scan(scan)
        return scan

    def add_odometry_cdr(self, data: bytes, topic: str = "/odom") -> None:
        try:
            tr = msgs.parse_odometry(data, topic)
        except InputError as e:
            with self._lock:
                self._bad(e)
            return
        with self._lock:
            self.counts["odometry"] += 1
            parent = tr.parent or self.frames.odom
            child = tr.child or self.frames.base
            self.tf.add(parent, child, tr.stamp, tr.pose)
            self._drain()

    def add_tf_cdr(self, data: bytes, topic: str = "/tf", static: bool = False) -> None:
        try:
            trs = msgs.parse_tf(data, topic)
        except InputError as e:
            with self._lock:
                self._bad(e)
            return
        with self._lock:
            for tr in trs:
                self.counts["transforms"] += 1
                self.tf.add(tr.parent, tr.child, tr.stamp, tr.pose, static=static)
            self._drain()

    def add_transform(
        self, parent: str, child: str, stamp: float, pose: Pose2, static: bool = False
    ) -> None:
        with self._lock:
            self.counts["transforms"] += 1
            self.tf.add(parent, child, stamp, pose, static=static)
            self._drain()

    def add_scan(self, scan: msgs.Scan, arrived: float | None = None) -> None:
        now = time.monotonic() if arrived is None else arrived
        with self._lock:
            self.counts["received"] += 1
            if scan.stamp in self._stamps:
                self.counts["duplicate"] += 1
                return
            if scan.stamp <= self._last_released:
                if scan.stamp == self._last_released:
                    self.counts["duplicate"] += 1
                else:
                    self.counts["late"] += 1
                return
            self._seq += 1
            heapq.heappush(self._pending, _Pending(scan.stamp, self._seq, scan, now))
            self._stamps.add(scan.stamp)
            while len(self._pending) > self.max_pending:
                self.counts["overflow"] += 1
                self._release(heapq.heappop(self._pending), None, "overflow")
            self._drain()

    # -- the buffer --
    def poll(self, now: float | None = None) -> None:
        """Release scans that waited longer than ``max_wait`` (call periodically)."""
        with self._lock:
            self._drain(time.monotonic() if now is None else now)

    def flush(self) -> None:
        """Release everything buffered (end of a replay): waiting scans go without odometry."""
        with self._lock:
            self._drain(float("inf"))

    def _drain(self, now: float | None = None) -> None:
        f = self.frames
        while self._pending:
            p = self._pending[0]
            st, odom = self.tf.lookup(f.odom, f.base, p.stamp)
            if st == "ok":
                heapq.heappop(self._pending)
                self._release(p, odom, "released")
                continue
            if st == "gap":
                heapq.heappop(self._pending)
                self._release(p, None, "tf_gap")
                continue
            t = time.monotonic() if now is None else now
            if t - p.arrived >= self.max_wait:
                heapq.heappop(self._pending)
                self._release(p, None, "no_odometry")
                continue
            break  # the oldest scan waits; every later one waits behind it (stamp order)

    def _release(self, p: _Pending, odom: Pose2 | None, why: str) -> None:
        self._stamps.discard(p.stamp)
        if why != "overflow":
            self.counts[why] += 1
        if odom is None and self.require_odometry:
            return
        self._last_released = max(self._last_released, p.stamp)
        s = p.scan
        f = self.frames
        off = Pose2()
        if s.frame_id and s.frame_id != f.base:
            st, lk = self.tf.lookup(f.base, s.frame_id, p.stamp)
            if st == "ok" and lk is not None:
                off = lk
        rec = ScanRecord(
            timestamp=s.stamp,
            timestamp_text=s.stamp_text,
            ranges=s.ranges,
            angle_min=s.angle_min,
            angle_increment=s.angle_increment,
            range_min=s.range_min,
            range_max=s.range_max,
            odom=odom,
            laser_offset=off,
            index=self._index,
            line=0,
            source="sensor_msgs/LaserScan",
        )
        self._index += 1
        r = Released(rec, p.arrived, odom is not None)
        if self._on_release is not None:
            self._on_release(r)
        else:
            self._ready.append(r)
            self._cv.notify_all()

    # -- output (the SLAM thread) --
    def pop(self, timeout: float | None = None) -> Released | None:
        """The next released scan, waiting up to ``timeout`` s (None: don't wait)."""
        with self._cv:
            if not self._ready and timeout:
                self._cv.wait_for(lambda: bool(self._ready), timeout)
            self._drain()
            return self._ready.popleft() if self._ready else None

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    @property
    def ready(self) -> int:
        with self._lock:
            return len(self._ready)

    def stats(self) -> dict[str, object]:
        with self._lock:
            return {
                **self.counts,
                "pending": len(self._pending),
                "ready": len(self._ready),
                "errors": list(self.errors)[-5:],
            }
