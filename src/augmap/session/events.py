"""A session's change events: the version counter, the retained history and the subscribers.

One update increments ``version`` once and emits one :class:`ChangeEvent` per layer it changed.
Subscribers are called in the updating thread after the session's lock is released.
``changes_since(version)`` answers a reconnecting client: the retained events after
``version``, or one full-window event per layer at the current version when ``version`` is
older than the history (or ahead of it: a client of an earlier run of a reopened session).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from augmap.grid.spec import Window

if TYPE_CHECKING:
    from augmap.edits.log import EditRecord

#: The layers a session serves (see :mod:`augmap.session`), in the order of a full refresh.
LAYERS = (
    "robot",
    "hmd",
    "edits",
    "objects",
    "dynamic",
    "augmented",
    "costmap",
    "keepout",
    "provenance",
)
#: Events kept for ``changes_since``.
EVENT_HISTORY = 4096


@dataclass(frozen=True, slots=True)
class ChangeEvent:
    """``layer`` changed inside ``window`` (cells) at ``version`` (UNIX ``time``)."""

    version: int
    layer: str
    window: Window
    time: float

    def to_json(self) -> dict[str, Any]:
        """The event as JSON (version, layer, window, time)."""
        return {
            "version": self.version,
            "layer": self.layer,
            "window": self.window.as_list(),
            "time": self.time,
        }


class EditChanges(list[ChangeEvent]):
    """What an undo or redo returns: its events (a list, like every update) and, in
    ``records``, the edit records it changed (empty when there was nothing to undo or redo)."""

    def __init__(
        self, events: Iterable[ChangeEvent] = (), records: tuple[EditRecord, ...] = ()
    ) -> None:
        super().__init__(events)
        self.records = records


class EventStream:
    """Versions, history and subscribers of one session (thread-safe)."""

    def __init__(self, version: int = 0, history: int = EVENT_HISTORY) -> None:
        self.version = version
        self._events: deque[ChangeEvent] = deque(maxlen=history)
        self._subs: list[Callable[[ChangeEvent], None]] = []
        self._lock = threading.RLock()

    def subscribe(self, callback: Callable[[ChangeEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` for every future event; returns the unsubscribe function."""
        with self._lock:
            self._subs.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subs:
                    self._subs.remove(callback)

        return unsubscribe

    def changes_since(self, version: int, full: Window) -> list[ChangeEvent]:
        """Events after ``version``, or a full refresh (``full``: the whole grid)."""
        with self._lock:
            if version == self.version:
                return []
            oldest = self._events[0].version if self._events else self.version + 1
            if version + 1 < oldest or version > self.version:
                now = time.time()
                return [ChangeEvent(self.version, name, full, now) for name in ("spec", *LAYERS)]
            return [e for e in self._events if e.version > version]

    def emit(self, changes: Iterable[tuple[str, Window]]) -> list[ChangeEvent]:
        """Record one version's events (call under the session's lock; notify afterwards)."""
        with self._lock:
            now = time.time()
            self.version += 1
            events = [ChangeEvent(self.version, name, win, now) for name, win in changes]
            self._events.extend(events)
            return events

    def notify(self, events: list[ChangeEvent]) -> list[ChangeEvent]:
        """Call the subscribers (outside the session's lock)."""
        with self._lock:
            subs = list(self._subs)
        for e in events:
            for cb in subs:
                cb(e)
        return events
