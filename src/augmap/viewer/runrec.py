"""A whole run in one MCAP file at a simulated clock (``augmap demo`` writes ``run.mcap``).

:class:`RunRecording` follows the run's session (the maps as they grow, objects, edits, the robot
and headset poses) and takes what the session does not hold from the run itself, each at its
own simulated time ``t`` (seconds): laser scans, the robot's plan, tracked people with their
predicted covariance, events (changes seen, collisions) for the log panel and figures for the
plot panel. Calls must come in time order; the session part is flushed at most every
``session_period`` seconds of simulated time (and at every call that moves the clock past it).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy.typing as npt

from augmap.geometry import Pose2
from augmap.viewer import messages as m
from augmap.viewer.channels import SessionPublisher
from augmap.viewer.record import Recording


class RunRecording:
    """Everything of a simulated run, at simulated time (see the module docstring)."""

    def __init__(
        self, path: str | Path, session_period: float = 0.5, full_interval: float = 5.0
    ) -> None:
        self._t_ns = 0
        self.rec = Recording(path, clock=self.now_ns)
        self.session_period = float(session_period)
        self.full_interval = float(full_interval)
        self.publisher: SessionPublisher | None = None
        self._last_flush: float | None = None
        self._t = 0.0

    @property
    def path(self) -> Path:
        """The MCAP file being written."""
        return self.rec.path

    def now_ns(self) -> int:
        """The current simulated time (ns) every message is stamped with."""
        return self._t_ns

    def _at(self, t: float) -> None:
        t = max(float(t), self._t)  # never backwards: MCAP players expect time order
        self._t = t
        self._t_ns = int(round(t * 1e9))
        if self.publisher is not None and (
            self._last_flush is None or t - self._last_flush >= self.session_period
        ):
            self._last_flush = t
            self.publisher.flush()

    # -- the session -------------------------------------------------------------------------
    def follow(self, session: Any, laser: Pose2 | None = None) -> Any:
        """Follow ``session`` from now on (returns it, to wrap a session factory)."""
        if self.publisher is not None:
            self.publisher.detach()
        self.publisher = SessionPublisher(
            session, self.rec.channels, self.now_ns, self.full_interval, laser_offset=laser
        ).attach()
        self.publisher.flush(force=True)
        return session

    def step(self, t: float) -> None:
        """The run's clock moved to ``t`` (flushes the session's changes when due)."""
        self._at(t)

    # -- what the session does not hold ------------------------------------------------------
    def scan(
        self,
        t: float,
        ranges: npt.ArrayLike,
        angle_min: float,
        angle_increment: float,
        max_range: float | None = None,
    ) -> None:
        """A laser scan in the ``laser`` frame at time ``t``."""
        self._at(t)
        self.rec.log_scan(ranges, angle_min, angle_increment, max_range)

    def robot(self, t: float, pose: Pose2) -> None:
        """The robot's pose (map frame) at time ``t``."""
        self._at(t)
        if self.publisher is not None:
            self.publisher.set_robot(pose)

    def plan(self, t: float, points: Sequence[Sequence[float]]) -> None:
        """The robot's current plan (map-frame metres)."""
        self._at(t)
        if self.publisher is not None:
            self.publisher.set_path(points)

    def people(self, t: float, people: Sequence[m.PersonState]) -> None:
        """Tracked (or true) people with their predicted covariance."""
        self._at(t)
        if self.publisher is not None:
            self.publisher.set_people(people)

    def event(self, t: float, text: str, level: str = "info", name: str = "augmap") -> None:
        """A line for the log panel (a change seen, a collision, a loop closure).

        An event told after the clock passed its time is written at its own time (MCAP readers
        order messages by log time through the file's index) without moving the clock back.
        """
        if t >= self._t:
            self._at(t)
            self.rec.log_event(text, level, name)
            return
        t_ns = int(round(float(t) * 1e9))
        msg = m.log_message(text, t_ns, level, name)
        self.rec.channels.log.log(msg, log_time=t_ns)

    def metrics(self, t: float, values: dict[str, float]) -> None:
        """Figures for the plot panel at time ``t`` (a past ``t`` is written at its own time,
        as :meth:`event`)."""
        if t >= self._t:
            self._at(t)
            self.rec.log_metrics(values)
            return
        t_ns = int(round(float(t) * 1e9))
        self.rec.channels.metrics.log({k: float(v) for k, v in values.items()}, log_time=t_ns)

    def mesh(self, t: float, vertices: Any, faces: Any, transform: Any) -> None:
        """The headset's spatial mesh placed in the map."""
        self._at(t)
        if self.publisher is not None:
            self.publisher.log_mesh(vertices, faces, transform)

    def close(self) -> Path:
        """The final state and the file's summary (idempotent)."""
        if self.publisher is not None:
            self.publisher.detach()
            self.publisher.flush(force=True)
            self.publisher = None
        self.rec.close()
        return self.rec.path
