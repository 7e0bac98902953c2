"""The demo's ``run.mcap``: what the simulated run does, as it happens, for Foxglove.

:class:`DemoRecording` is the observer the mapping and patrol loops call with what they sense and
decide (``observe(kind, t, payload)`` at simulated time ``t``); it follows the run's session
through :class:`augmap.viewer.runrec.RunRecording` (the maps as they grow, objects, edits, robot
and headset poses) and adds, from the loops: laser scans (``/scan``, at most ``scan_hz``), the
robot's pose (the SLAM estimate) and plan, the tracked people with their covariance (at most
``people_hz``), collisions and the change monitor's reports on the log panel, and the figures
for the plot panel.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from augmap.viewer import messages as m
from augmap.viewer.runrec import RunRecording


class DemoRecording:
    """Observer of a demo run writing ``path`` (see the module doc)."""

    def __init__(self, path: str | Path, scan_hz: float = 5.0, people_hz: float = 2.0) -> None:
        self.run = RunRecording(path)
        self.scan_period = 1.0 / float(scan_hz)
        self.people_period = 1.0 / float(people_hz)
        self._next_scan = 0.0
        self._next_people = 0.0
        self.counts: dict[str, int] = {}

    @property
    def path(self) -> Path:
        """The MCAP file."""
        return self.run.path

    def follow(self, session: Any) -> Any:
        """Follow the run's session (returns it, to wrap the session factory)."""
        return self.run.follow(session)

    def __call__(self, kind: str, t: float, payload: Any = None) -> None:
        """One observation of the run at simulated time ``t`` (s)."""
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == "tick":
            self.run.step(t)
        elif kind == "scan":
            if t >= self._next_scan:
                self._next_scan = t + self.scan_period
                s, est = payload if isinstance(payload, tuple) else (payload, None)
                if est is not None:
                    self.run.robot(t, est)
                self.run.scan(t, s.ranges, s.angle_min, s.angle_increment, s.range_max)
        elif kind == "plan":
            self.run.plan(t, [(float(p[0]), float(p[1])) for p in payload])
        elif kind == "people":
            if t >= self._next_people:
                self._next_people = t + self.people_period
                self.run.people(t, [_person(tr) for tr in payload])
        elif kind == "event":
            text, level = payload if isinstance(payload, tuple) else (str(payload), "info")
            self.run.event(t, text, level)
        elif kind == "metrics":
            self.run.metrics(t, {k: float(v) for k, v in payload.items()})
        else:
            raise ValueError(f"unknown observation kind {kind!r}")

    def close(self) -> Path:
        """Finish the file (idempotent)."""
        return self.run.close()


def _person(tr: Any) -> m.PersonState:
    """A tracker track as the scene draws it: position, velocity, covariance, 2 s ahead."""
    x, y = (float(v) for v in tr.position)
    vx, vy = (float(v) for v in tr.velocity)
    _, cov = tr.predict(0.0)
    means, _ = tr.predict_path(2.0, 4)
    return m.PersonState(
        id=f"track/{tr.id}",
        x=x,
        y=y,
        vx=vx,
        vy=vy,
        cov=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
        predicted=tuple((float(a), float(b)) for a, b in means),
    )
