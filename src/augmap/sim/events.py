"""What a patrol robot reports to its guards: people seen, objects added, removed or moved.

:class:`ChangeMonitor` compares what the camera sees during the patrol with the semantic map
built while mapping, and tells **one story per object**:

- a detection of a class at a place where the map holds an object of that class confirms it;
- detections of a class where the map holds none are clustered; a cluster seen in at least
  ``confirm`` frames over ``confirm_time`` seconds is a *new* object;
- a mapped object whose place is in the camera's view with a clear line of sight (the measured
  depth there is not nearer than the object) but which is not detected in ``miss_frames``
  consecutive such views is *gone*;
- a gone object seen in place again before anything was reported is not gone (a missed
  detection or a person standing in the way);
- a gone object and a new one of the same class are the same object: one **moved** event (the
  mapped object's id and history, where it was and where it is now);
- a new object that cannot be a mapped one that moved (every mapped object of its class has
  been seen in place lately, or none exists) is **added** at once; a gone object with no new
  one of its class is **removed**. When the story is not clear yet (a new chair while another
  chair has not been checked), the event waits up to ``pair_window`` seconds for the other half
  of a move; :meth:`ChangeMonitor.finish` settles what is still waiting at the end.

Each object is reported once. People are reported when the tracker confirms a new track
(:meth:`ChangeMonitor.person`). Events are plain dicts (``t`` in patrol seconds, ``kind``,
``class``, ``x``, ``y``, ``object`` id, and for mapped objects their ``history``: first and last
seen while mapping, times seen and class probabilities), written one JSON object per line to
``events.jsonl``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from augmap.merge.objects import ObjectAction
from augmap.typing import FloatArray

KINDS = ("person", "added", "removed", "moved")
"""Event kinds."""


@dataclass
class _Known:
    id: int
    cls: str
    xy: tuple[float, float]
    polygon: Any
    history: dict[str, Any]
    misses: int = 0
    gone_at: float | None = None
    reported: bool = False
    seen: float = -math.inf


@dataclass
class _Candidate:
    cls: str
    xy: FloatArray
    hits: int
    first: float
    last: float
    confirmed_at: float | None = None
    known: int | None = None


@dataclass
class ChangeMonitor:
    """Patrol-time change detection against the semantic map (see the module docstring).

    Attributes:
        match_distance: a detection within this distance of a mapped object's footprint
            confirms it (m).
        cluster_distance: detections closer than this belong to one candidate (m).
        confirm, confirm_time: frames and seconds a candidate needs to be a new object.
        miss_frames: consecutive clear views without a detection before an object is gone.
        view_range: (min, max) distance at which a mapped object is checked (m).
        pair_window: how long (s) a new or gone object waits for the other half of a move
            when one is possible.
        verify_time: a mapped object seen in place within this many seconds cannot be the
            origin of a move.
    """

    match_distance: float = 0.5
    cluster_distance: float = 0.5
    confirm: int = 3
    confirm_time: float = 1.0
    miss_frames: int = 4
    view_range: tuple[float, float] = (0.6, 4.0)
    pair_window: float = 60.0
    verify_time: float = 60.0
    known: list[_Known] = field(default_factory=list)
    candidates: list[_Candidate] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    _people: set[int] = field(default_factory=set)
    _next_id: int = 1

    def set_map(self, objects: list[Any]) -> None:
        """The semantic map's objects (``id``, ``class_name``, ``centroid``, ``polygon``,
        ``action``; the history fields when present); only obstacles ("occupy") are watched."""
        self.known = []
        for o in objects:
            if ObjectAction.parse(o.action) != ObjectAction.OCCUPY:
                continue
            hist = o.history() if hasattr(o, "history") else {"id": o.id, "class": o.class_name}
            self.known.append(
                _Known(
                    int(o.id),
                    o.class_name,
                    (float(o.centroid[0]), float(o.centroid[1])),
                    o.polygon,
                    hist,
                )
            )
        self._next_id = max([k.id for k in self.known], default=0) + 1

    def person(self, t: float, track_id: int, xy: FloatArray) -> dict[str, Any] | None:
        """A confirmed people track; reported once per track."""
        if track_id in self._people:
            return None
        self._people.add(track_id)
        ev = {
            "t": round(t, 2),
            "kind": "person",
            "class": "person",
            "track": int(track_id),
            "x": round(float(xy[0]), 3),
            "y": round(float(xy[1]), 3),
        }
        self.events.append(ev)
        return ev

    def observe(
        self, t: float, detections: list[tuple[str, FloatArray]], visible: Any
    ) -> list[dict[str, Any]]:
        """One frame: detections as (class, map xy) and a visibility test for map points.

        Args:
            t: patrol time (s).
            detections: (class, (2,) map xy) of each non-person detection.
            visible: callable (xy (2,)) -> bool: the place is in view with a clear line of sight.
        Returns:
            The events this frame produced.
        """
        from shapely.geometry import Point

        out: list[dict[str, Any]] = []
        matched: set[int] = set()
        for cls, xy in detections:
            p = Point(float(xy[0]), float(xy[1]))
            best, best_d = -1, math.inf
            for i, k in enumerate(self.known):
                if k.cls != cls or k.reported:
                    continue
                d = (
                    float(k.polygon.distance(p))
                    if k.polygon is not None
                    else math.hypot(xy[0] - k.xy[0], xy[1] - k.xy[1])
                )
                if d < best_d:
                    best, best_d = i, d
            if best >= 0 and best_d <= self.match_distance:
                matched.add(best)
                k = self.known[best]
                k.misses = 0
                k.seen = t
                k.gone_at = None  # seen in place again before its removal was told: not gone
                continue
            self._candidate(t, cls, np.asarray(xy, dtype=np.float64))
        for i, k in enumerate(self.known):
            if i in matched or k.gone_at is not None:
                continue
            if visible(np.asarray(k.xy)):
                k.misses += 1
                if k.misses >= self.miss_frames:
                    k.gone_at = t
        self._settle(t, out, final=False)
        return out

    def finish(self, t: float) -> list[dict[str, Any]]:
        """The end of the patrol: what still waits for a pair is reported as it stands."""
        out: list[dict[str, Any]] = []
        self._settle(t, out, final=True)
        return out

    def _candidate(self, t: float, cls: str, xy: FloatArray) -> None:
        for c in self.candidates:
            if c.cls == cls and float(np.hypot(*(c.xy - xy))) <= self.cluster_distance:
                c.xy = (c.xy * c.hits + xy) / (c.hits + 1)
                c.hits += 1
                c.last = t
                if (
                    c.confirmed_at is None
                    and c.hits >= self.confirm
                    and c.last - c.first >= self.confirm_time
                ):
                    c.confirmed_at = t
                return
        self.candidates.append(_Candidate(cls, xy.copy(), 1, t, t))

    def _could_have_moved(self, cls: str, t: float) -> bool:
        """A mapped object of ``cls`` not seen in place lately may be the one that moved."""
        return any(
            k.cls == cls and k.gone_at is None and not k.reported and t - k.seen > self.verify_time
            for k in self.known
        )

    def _settle(self, t: float, out: list[dict[str, Any]], final: bool) -> None:
        """Pair gone and new objects into moves; report what is clear (or due)."""
        new = [c for c in self.candidates if c.confirmed_at is not None and c.known is None]
        gone = [k for k in self.known if k.gone_at is not None and not k.reported]
        for c in new:
            pairs = [k for k in gone if k.cls == c.cls and not k.reported]
            if not pairs:
                continue
            k = min(pairs, key=lambda k: math.hypot(k.xy[0] - c.xy[0], k.xy[1] - c.xy[1]))
            k.reported = True
            c.known = k.id
            out.append(
                self._emit(
                    t,
                    "moved",
                    c.cls,
                    c.xy,
                    object=k.id,
                    from_x=round(k.xy[0], 3),
                    from_y=round(k.xy[1], 3),
                    history=k.history,
                )
            )
            self._watch(c, k.id, k.history)
        for c in new:
            if c.known is not None:
                continue
            assert c.confirmed_at is not None
            due = final or t - c.confirmed_at >= self.pair_window
            if due or not self._could_have_moved(c.cls, t):
                oid = self._next_id
                self._next_id += 1
                c.known = oid
                out.append(self._emit(t, "added", c.cls, c.xy, object=oid))
                self._watch(c, oid, {"id": oid, "class": c.cls, "first_seen": c.first})
        for k in self.known:
            # a gone object waits for a new one of its class to turn up elsewhere
            if k.gone_at is None or k.reported:
                continue
            if final or t - k.gone_at >= self.pair_window:
                k.reported = True
                out.append(self._emit(t, "removed", k.cls, k.xy, object=k.id, history=k.history))

    def _watch(self, c: _Candidate, oid: int, history: dict[str, Any]) -> None:
        """A new object (added, or a moved one at its new place) is watched like mapped ones."""
        self.known.append(
            _Known(oid, c.cls, (float(c.xy[0]), float(c.xy[1])), None, history, seen=c.last)
        )

    def _emit(self, t: float, kind: str, cls: str, xy: Any, **extra: Any) -> dict[str, Any]:
        ev: dict[str, Any] = {
            "t": round(t, 2),
            "kind": kind,
            "class": cls,
            "x": round(float(xy[0]), 3),
            "y": round(float(xy[1]), 3),
            **extra,
        }
        self.events.append(ev)
        return ev

    def counts(self) -> dict[str, int]:
        """Number of events by kind."""
        out: dict[str, int] = {}
        for e in self.events:
            out[e["kind"]] = out.get(e["kind"], 0) + 1
        return out


def scripted_reported(
    changes: list[Any],
    world_objects: dict[str, Any],
    events: list[dict[str, Any]],
    tolerance: float = 0.8,
) -> list[dict[str, Any]]:
    """Which scripted changes the patrol reported (an event of the right kind, class and place).

    A ``move`` counts when a ``moved`` event of the object's class lies within ``tolerance`` of
    the new pose (and came from near the old one); an ``add`` when an ``added`` one does; a
    ``remove`` when a ``removed`` one does at the object's old place.
    """
    out = []
    for ch in changes:
        obj = ch.obj if ch.action == "add" else world_objects.get(ch.object_id)
        if obj is None:
            continue
        cls = obj.cls
        ok = False
        for e in events:
            if e["class"] != cls or e["t"] < ch.time:
                continue
            ex, ey = e["x"], e["y"]
            if ch.action == "add" and e["kind"] == "added":
                ok = math.hypot(ex - obj.pose.x, ey - obj.pose.y) <= tolerance
            elif ch.action == "move" and e["kind"] == "moved" and ch.pose is not None:
                fx, fy = e.get("from_x", math.inf), e.get("from_y", math.inf)
                ok = (
                    math.hypot(ex - ch.pose.x, ey - ch.pose.y) <= tolerance
                    and math.hypot(fx - obj.pose.x, fy - obj.pose.y) <= tolerance
                )
            elif ch.action == "remove" and e["kind"] == "removed":
                ok = math.hypot(ex - obj.pose.x, ey - obj.pose.y) <= tolerance
            if ok:
                break
        out.append(
            {
                "time": ch.time,
                "action": ch.action,
                "object": ch.object_id,
                "class": cls,
                "reported": ok,
            }
        )
    return out
