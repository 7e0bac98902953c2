"""A planar TF buffer: stamped transforms per edge, static edges, chain lookups at a time.

Like tf2's buffer, each frame has one parent; a lookup composes the edges from the source frame up
to the common ancestor and down to the target, each dynamic edge interpolated at the stamp
(linear in x, y, shortest-arc in yaw). Transforms may arrive late or out of order: each edge keeps
its samples sorted (bounded by ``cache_s`` of message time).

``status(target, source, t)`` tells why a lookup cannot be answered yet:

- ``ok``: every edge brackets ``t`` (or is static);
- ``wait``: some edge's newest sample is older than ``t``: a later message may still bracket it;
- ``gap``: some edge has no sample within ``max_gap`` of ``t`` on one side (too old for the
  cache, or a hole in the stream longer than ``max_gap``): waiting will not help;
- ``unknown``: the frames are not connected (yet).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal

from augmap.geometry import Pose2, wrap_angle

Status = Literal["ok", "wait", "gap", "unknown"]


@dataclass
class _Edge:
    parent: str
    static: bool = False
    stamps: list[float] = field(default_factory=list)
    poses: list[Pose2] = field(default_factory=list)

    def add(self, t: float, pose: Pose2, cache_s: float) -> bool:
        """Insert a sample; False if it duplicates one already there (same stamp)."""
        k = bisect.bisect_left(self.stamps, t)
        if k < len(self.stamps) and self.stamps[k] == t:
            self.poses[k] = pose
            return False
        self.stamps.insert(k, t)
        self.poses.insert(k, pose)
        if self.stamps and self.stamps[-1] - self.stamps[0] > cache_s:
            cut = bisect.bisect_left(self.stamps, self.stamps[-1] - cache_s)
            del self.stamps[:cut]
            del self.poses[:cut]
        return True

    def at(self, t: float, max_gap: float) -> tuple[Status, Pose2 | None]:
        if self.static:
            return "ok", self.poses[-1]
        ts = self.stamps
        if not ts:
            return "wait", None
        k = bisect.bisect_left(ts, t)
        if k < len(ts) and ts[k] == t:
            return "ok", self.poses[k]
        if k == len(ts):
            return "wait", None
        if k == 0:
            return "gap", None
        t0, t1 = ts[k - 1], ts[k]
        if t1 - t0 > max_gap:
            return "gap", None
        a, b = self.poses[k - 1], self.poses[k]
        f = (t - t0) / (t1 - t0)
        dyaw = wrap_angle(b.yaw - a.yaw)
        return "ok", Pose2(a.x + f * (b.x - a.x), a.y + f * (b.y - a.y), a.yaw + f * dyaw)

    @property
    def latest(self) -> float:
        return self.stamps[-1] if self.stamps else -math.inf


class TfBuffer:
    """Transforms by child frame (one parent each); see the module doc.

    Args:
        cache_s: message time kept per dynamic edge (s).
        max_gap: the longest hole between two samples that is still interpolated (s).
    """

    def __init__(self, cache_s: float = 60.0, max_gap: float = 1.0) -> None:
        self.cache_s = float(cache_s)
        self.max_gap = float(max_gap)
        self._edges: dict[str, _Edge] = {}
        self.counts: dict[str, int] = {"transforms": 0, "duplicates": 0, "reparented": 0}

    def add(self, parent: str, child: str, stamp: float, pose: Pose2, static: bool = False) -> None:
        parent, child = parent.strip("/"), child.strip("/")
        if not parent or not child or parent == child:
            return
        e = self._edges.get(child)
        if e is None or e.parent != parent or e.static != static:
            if e is not None:
                self.counts["reparented"] += 1
            e = _Edge(parent, static)
            self._edges[child] = e
        self.counts["transforms"] += 1
        if static:
            e.stamps, e.poses = [stamp], [pose]
            return
        if not e.add(stamp, pose, self.cache_s):
            self.counts["duplicates"] += 1

    def frames(self) -> set[str]:
        out = set(self._edges)
        out.update(e.parent for e in self._edges.values())
        return out

    def _chain(self, frame: str) -> list[str]:
        chain = [frame]
        seen = {frame}
        while chain[-1] in self._edges:
            p = self._edges[chain[-1]].parent
            if p in seen:
                break
            chain.append(p)
            seen.add(p)
        return chain

    def _to_ancestor(self, frame: str, ancestor: str, t: float) -> tuple[Status, Pose2]:
        """Pose of ``frame`` in ``ancestor`` at ``t`` (frame is below ancestor)."""
        acc = Pose2()
        f = frame
        worst: Status = "ok"
        while f != ancestor:
            e = self._edges[f]
            st, p = e.at(t, self.max_gap)
            if st != "ok":
                worst = "gap" if st == "gap" or worst == "gap" else "wait"
            else:
                assert p is not None
                acc = p @ acc
            f = e.parent
        return worst, acc

    def lookup(self, target: str, source: str, t: float) -> tuple[Status, Pose2 | None]:
        """(status, pose of ``source`` in ``target`` at ``t``); the pose only when ``ok``."""
        target, source = target.strip("/"), source.strip("/")
        if target == source:
            return "ok", Pose2()
        a, b = self._chain(source), self._chain(target)
        common = next((f for f in a if f in set(b)), None)
        if common is None:
            return "unknown", None
        s1, src_in = self._to_ancestor(source, common, t)
        s2, tgt_in = self._to_ancestor(target, common, t)
        if s1 == "gap" or s2 == "gap":
            return "gap", None
        if s1 == "wait" or s2 == "wait":
            return "wait", None
        return "ok", tgt_in.inverse() @ src_in

    def latest_common(self, target: str, source: str) -> float | None:
        """The newest stamp every dynamic edge between the two frames has reached."""
        target, source = target.strip("/"), source.strip("/")
        a, b = self._chain(source), self._chain(target)
        common = next((f for f in a if f in set(b)), None)
        if common is None:
            return None
        t = math.inf
        for chain in (a, b):
            for f in chain[: chain.index(common)]:
                e = self._edges[f]
                if not e.static:
                    t = min(t, e.latest)
        return t if math.isfinite(t) else None
