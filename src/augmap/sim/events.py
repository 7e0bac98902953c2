"""What a patrol robot reports to its guards: people seen, objects that appeared, moved or left.

:class:`ChangeMonitor` compares what the camera sees during the patrol with the semantic map
built while mapping:

- a detection of a class at a place where the map holds an object of that class confirms it;
- detections of a class where the map holds none are clustered; a cluster seen in at least
  ``confirm`` frames over ``confirm_time`` seconds is an object that **appeared**;
- a mapped object whose place is in the camera's view with a clear line of sight (the measured
  depth there is not nearer than the object) but which is not detected in ``miss_frames``
  consecutive such views is **missing**;
- an appeared and a missing object of the same class make one **moved** event.

People are reported when the tracker confirms a new track (:meth:`ChangeMonitor.person`).
Events are plain dicts (``t`` in patrol seconds, ``kind``, ``class``, ``x``, ``y``, ...), written
one JSON object per line to ``events.jsonl``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.merge.objects import ObjectAction

FloatArray = npt.NDArray[np.float64]


@dataclass
class _Known:
    key: str
    cls: str
    xy: tuple[float, float]
    polygon: Any
    misses: int = 0
    missing: bool = False
    seen: float = -math.inf


@dataclass
class _Candidate:
    cls: str
    xy: FloatArray
    hits: int
    first: float
    last: float
    reported: bool = False


@dataclass
class ChangeMonitor:
    """Patrol-time change detection against the semantic map (see the module docstring).

    Attributes:
        match_distance: a detection within this distance of a mapped object's footprint
            confirms it (m).
        cluster_distance: detections closer than this belong to one candidate (m).
        confirm, confirm_time: frames and seconds a candidate needs to become an event.
        miss_frames: consecutive clear views without a detection before "missing".
        view_range: (min, max) distance at which a mapped object is checked (m).
    """

    match_distance: float = 0.5
    cluster_distance: float = 0.5
    confirm: int = 3
    confirm_time: float = 1.0
    miss_frames: int = 4
    view_range: tuple[float, float] = (0.6, 4.0)
    known: list[_Known] = field(default_factory=list)
    candidates: list[_Candidate] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    _people: set[int] = field(default_factory=set)

    def set_map(self, objects: list[Any]) -> None:
        """The semantic map's objects (``class_name``, ``centroid``, ``polygon``)."""
        self.known = [
            _Known(
                f"map#{o.id}", o.class_name, (float(o.centroid[0]), float(o.centroid[1])), o.polygon
            )
            for o in objects
            if ObjectAction.parse(o.action) == ObjectAction.OCCUPY
        ]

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
                if k.cls != cls or k.missing:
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
                self.known[best].misses = 0
                self.known[best].seen = t
                continue
            self._candidate(t, cls, xy, out)
        for i, k in enumerate(self.known):
            if i in matched or k.missing:
                continue
            if visible(np.asarray(k.xy)):
                k.misses += 1
                if k.misses >= self.miss_frames:
                    k.missing = True
                    out.append(self._emit(t, "missing", k.cls, k.xy, object=k.key))
        self._pair(t, out)
        return out

    def _candidate(self, t: float, cls: str, xy: FloatArray, out: list[dict[str, Any]]) -> None:
        for c in self.candidates:
            if c.cls == cls and float(np.hypot(*(c.xy - xy))) <= self.cluster_distance:
                c.xy = (c.xy * c.hits + xy) / (c.hits + 1)
                c.hits += 1
                c.last = t
                if (
                    not c.reported
                    and c.hits >= self.confirm
                    and c.last - c.first >= self.confirm_time
                ):
                    c.reported = True
                    key = f"new#{len(self.known)}"
                    self.known.append(
                        _Known(key, cls, (float(c.xy[0]), float(c.xy[1])), None, seen=t)
                    )
                    out.append(self._emit(t, "appeared", cls, c.xy, object=key))
                return
        self.candidates.append(_Candidate(cls, np.asarray(xy, dtype=np.float64), 1, t, t))

    def _pair(self, t: float, out: list[dict[str, Any]]) -> None:
        """An unpaired 'appeared' and 'missing' of one class make a 'moved'."""
        appeared = [e for e in self.events if e["kind"] == "appeared" and not e.get("paired")]
        missing = [e for e in self.events if e["kind"] == "missing" and not e.get("paired")]
        for a in appeared:
            for m in missing:
                if m.get("paired") or m["class"] != a["class"]:
                    continue
                a["paired"] = m["paired"] = True
                out.append(
                    self._emit(
                        t,
                        "moved",
                        a["class"],
                        (a["x"], a["y"]),
                        from_x=m["x"],
                        from_y=m["y"],
                        object=m["object"],
                    )
                )
                break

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

    A ``move`` counts when a ``moved`` event (or an ``appeared`` one) of the object's class lies
    within ``tolerance`` of the new pose; an ``add`` when an ``appeared`` one does; a ``remove``
    when a ``missing`` (or ``moved``, from there) one does at the object's old place.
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
            if ch.action == "add" and e["kind"] == "appeared":
                ok = math.hypot(ex - obj.pose.x, ey - obj.pose.y) <= tolerance
            elif ch.action == "move" and e["kind"] in ("moved", "appeared") and ch.pose is not None:
                ok = math.hypot(ex - ch.pose.x, ey - ch.pose.y) <= tolerance
            elif ch.action == "remove" and e["kind"] in ("missing", "moved"):
                fx, fy = (
                    (e.get("from_x", ex), e.get("from_y", ey)) if e["kind"] == "moved" else (ex, ey)
                )
                ok = math.hypot(fx - obj.pose.x, fy - obj.pose.y) <= tolerance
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
