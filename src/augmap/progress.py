"""Progress of long commands, always on stderr (stdout stays for results).

On a terminal it is a rich bar (redrawn at most ten times a second, gone when the work ends).
Off a terminal (CI, logs, ``| tee``, a pipe) it is plain lines: one every ``period`` seconds
while the work runs, and one when it ends; work done within the first period writes nothing
(short commands keep their logs short)::

    slam: 1250/4000 scans (31%), 250 scans/s, 5 s elapsed, about 11 s left
    slam: 2500/4000 scans (62%), 250 scans/s, 10 s elapsed, about 6 s left
    slam: 3750/4000 scans (94%), 250 scans/s, 15 s elapsed, about 1 s left
    slam: done, 4000 scans in 16 s

The period is 5 s unless the environment variable ``AUGMAP_PROGRESS_PERIOD`` gives another
(seconds, > 0). Use it as a context manager::

    with Progress("slam", total=len(scans), unit="scans", enabled=not quiet) as prog:
        for i, scan in enumerate(scans):
            ...
            prog.update(i + 1)

A long run with phases (the demo's mapping, then patrol) passes ``phase=`` to
:meth:`Progress.update`: a new phase gets its own bar, or its own lines.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, TextIO

from augmap.errors import InputError

#: seconds between plain progress lines off a terminal, unless the environment says otherwise
DEFAULT_PERIOD = 5.0
#: the environment variable overriding :data:`DEFAULT_PERIOD`
ENV_PERIOD = "AUGMAP_PROGRESS_PERIOD"
#: the fastest a terminal bar is redrawn (seconds)
TTY_REFRESH = 0.1


def progress_period() -> float:
    """Seconds between plain lines: ``AUGMAP_PROGRESS_PERIOD`` or :data:`DEFAULT_PERIOD`."""
    raw = os.environ.get(ENV_PERIOD, "").strip()
    if not raw:
        return DEFAULT_PERIOD
    try:
        v = float(raw)
    except ValueError:
        raise InputError(f"{ENV_PERIOD}={raw!r} is not a number of seconds") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{ENV_PERIOD}={raw!r} must be a positive number of seconds")
    return v


def _seconds(s: float) -> str:
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


def _count(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() or v >= 100 else f"{v:.1f}"


class Progress:
    """A long task's progress on stderr (module docstring).

    Args:
        label: what is running (``slam``, ``hmd project``), the start of every line.
        total: the amount of work, if known (in ``unit``).
        unit: what is counted (``scans``, ``sweeps``, ``s`` of simulated time).
        enabled: False makes every call a no-op (``--quiet``).
        stream: where to write (stderr).
        tty: draw a bar (True) or plain lines (False); default: whether ``stream`` is a terminal.
        period: seconds between plain lines (default: :func:`progress_period`).
        clock: the time source (monotonic seconds).
    """

    def __init__(
        self,
        label: str,
        total: float | None = None,
        unit: str = "",
        *,
        enabled: bool = True,
        stream: TextIO | None = None,
        tty: bool | None = None,
        period: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.label = label
        self.unit = unit
        self.enabled = enabled
        self.stream: TextIO = sys.stderr if stream is None else stream
        if tty is None:
            isatty = getattr(self.stream, "isatty", None)
            tty = bool(isatty()) if callable(isatty) else False
        self.tty = tty
        self.period = progress_period() if period is None else float(period)
        self.clock = clock
        self.phase: str | None = None
        self.total = total
        self.done = 0.0
        self.message = ""
        self._t0 = self._phase_t0 = 0.0
        self._last = 0.0
        self._bar: Any = None
        self._tasks: dict[str | None, Any] = {}
        self._started = False
        self._printed = False

    # -- life cycle ------------------------------------------------------------------------------
    def __enter__(self) -> Progress:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(failed=exc_type is not None)

    def start(self) -> None:
        """Begin: the bar appears (on a terminal), the clock starts."""
        if not self.enabled or self._started:
            return
        self._started = True
        self._t0 = self._phase_t0 = self._last = self.clock()
        if self.tty:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                TextColumn("[bold]{task.fields[label]}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[unit]} {task.description}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=Console(file=self.stream, force_terminal=True),
                transient=True,
                auto_refresh=False,
            )
            self._bar.start()
            self._task(self.phase)

    def close(self, failed: bool = False) -> None:
        """End: the bar goes, or (if any line was written) the last line says how long it
        took, or where it stopped."""
        if not self.enabled or not self._started:
            return
        self._started = False
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
            return
        if not self._printed:
            return
        now = self.clock()
        took = _seconds(now - self._t0)
        if failed:
            self._line(f"stopped after {took}, at {self._where(now)}")
            return
        if self.phase is not None:
            self._line(f"done in {_seconds(now - self._phase_t0)}")
            self.phase = None
            self._line(f"done in {took}")
        else:
            amount = f", {_count(self.done)} {self.unit}".rstrip() if self.done else ""
            self._line(f"done{amount} in {took}")

    # -- progress -------------------------------------------------------------------------------
    def update(
        self,
        done: float,
        total: float | None = None,
        message: str = "",
        phase: str | None = None,
    ) -> None:
        """Say how far the work is (``done`` of ``total``, in ``unit``), with an optional
        short ``message`` and ``phase``. Cheap: call it as often as you like."""
        if not self.enabled:
            return
        if not self._started:
            self.start()
        now = self.clock()
        if phase != self.phase:
            if not self.tty and self.phase is not None and self._printed:
                self._line(f"done in {_seconds(now - self._phase_t0)}")
            if self.phase is not None:  # the first phase began with the work
                self._phase_t0 = now
            self.phase = phase
        if total is not None:
            self.total = total
        self.done = float(done)
        self.message = message
        final = self.total is not None and self.done >= self.total
        if self.tty:
            if now - self._last >= TTY_REFRESH or final:
                self._last = now
                task = self._task(phase)
                self._bar.update(task, completed=self.done, total=self.total, description=message)
                self._bar.refresh()
            return
        if now - self._last >= self.period:
            self._last = now
            self._line(self._where(now))

    # -- output ---------------------------------------------------------------------------------
    def _task(self, phase: str | None) -> Any:
        if phase not in self._tasks:
            label = self.label if phase is None else f"{self.label} {phase}"
            self._tasks[phase] = self._bar.add_task(
                "", total=self.total, label=label, unit=self.unit
            )
        return self._tasks[phase]

    def _where(self, now: float | None = None) -> str:
        now = self.clock() if now is None else now
        elapsed = now - self._phase_t0
        if self.total:
            share = min(max(self.done / self.total, 0.0), 1.0)
            parts = [f"{_count(self.done)}/{_count(self.total)} {self.unit} ({share:.0%})".strip()]
        else:
            parts = [f"{_count(self.done)} {self.unit}".strip()]
        if elapsed > 0 and self.done > 0:
            rate = self.done / elapsed
            parts.append(f"{rate:.3g} {self.unit}/s".replace(" /s", "/s"))
        parts.append(f"{_seconds(elapsed)} elapsed")
        if self.total and self.done > 0 and elapsed > 0 and self.done < self.total:
            parts.append(f"about {_seconds((self.total - self.done) * elapsed / self.done)} left")
        text = ", ".join(parts)
        return f"{text}; {self.message}" if self.message else text

    def _line(self, text: str) -> None:
        label = self.label if self.phase is None else f"{self.label} {self.phase}"
        self.stream.write(f"{label}: {text}\n")
        self.stream.flush()
        self._printed = True
