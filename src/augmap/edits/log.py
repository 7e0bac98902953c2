"""The ordered edit log: ids, authors, times, undo / redo, and rasterisation onto a layer.

The log keeps every edit ever accepted, in order. An edit is *active* until undone. Undo and
redo work globally or per author:

- ``undo(author=None)``: the most recent active edit (of ``author``, if given) becomes undone;
- ``redo(author=None)``: the most recently undone edit (of ``author``) that can still be redone
  becomes active again;
- a new edit by an author ends that author's redo history (their undone edits stay in the log,
  inactive, but can no longer be redone), as in any editor; other authors' redo stays.

:class:`EditRaster` is the rasterised state on a :class:`GridSpec`: per cell the human decision
code (``NONE``, ``FREE``, ``OCCUPIED``, ``UNKNOWN``) and the keep-out flag, obtained by painting
the active edits in log order (later edits paint over earlier ones; ``clear`` resets both). A new
edit paints only its own cells; an undo or redo repaints only the undone edit's window from the
active edits that overlap it, so both cost O(the edit's area x overlapping edits), not O(map).
A new or grown map gets a fresh raster (the edits are in metres). An edit that reaches beyond the
edit bound of the raster's grid (accepted on an earlier, larger map) paints nothing on it.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, replace

import numpy as np

from augmap.edits.ops import Action, Edit, EditBoundsError, check_bounds
from augmap.grid.spec import GridSpec, Window
from augmap.typing import BoolArray, I8Array, U8Array

NONE = 0
FREE = 1
OCCUPIED = 2
UNKNOWN = 3

_CODE = {Action.FREE: FREE, Action.OCCUPY: OCCUPIED, Action.UNKNOWN: UNKNOWN}


@dataclass(frozen=True, slots=True)
class EditRecord:
    """One accepted edit.

    Attributes:
        id: log id (1, 2, ... in acceptance order).
        author: who made it.
        time: UNIX time of acceptance (s).
        edit: the edit value.
        active: False once undone.
        redoable: an undone edit that redo may still bring back.
        undo_seq: order of the undo that deactivated it (larger = more recent), 0 if none.
    """

    id: int
    author: str
    time: float
    edit: Edit
    active: bool = True
    redoable: bool = False
    undo_seq: int = 0

    def to_json(self) -> dict[str, object]:
        """The EDITS.json item of the edit with its id, author, time (UNIX s) and active flag."""
        d = self.edit.to_json()
        d.update({"id": self.id, "author": self.author, "time": self.time, "active": self.active})
        return d


class EditLog:
    """Ordered edits with global and per-author undo / redo (no raster; see EditRaster)."""

    def __init__(self, records: list[EditRecord] | None = None) -> None:
        self._records: list[EditRecord] = list(records or [])
        self._index = {r.id: i for i, r in enumerate(self._records)}
        self._next_id = max((r.id for r in self._records), default=0) + 1
        self._undo_seq = max((r.undo_seq for r in self._records), default=0)

    def __len__(self) -> int:
        return len(self._records)

    @property
    def records(self) -> list[EditRecord]:
        """Every record, in log order (a copy of the list)."""
        return list(self._records)

    def active(self) -> list[EditRecord]:
        """The records not undone, in log order."""
        return [r for r in self._records if r.active]

    def get(self, edit_id: int) -> EditRecord:
        """The record of ``edit_id`` (KeyError when the log has none)."""
        return self._records[self._index[edit_id]]

    @property
    def next_id(self) -> int:
        """The id the next appended edit gets."""
        return self._next_id

    def append(
        self, edit: Edit, author: str, t: float | None = None
    ) -> tuple[EditRecord, list[EditRecord]]:
        """Add an edit; returns it and the records whose redo history ended (changed records)."""
        rec = EditRecord(self._next_id, author, _time.time() if t is None else float(t), edit)
        self._next_id += 1
        changed = []
        for i, r in enumerate(self._records):
            if r.redoable and r.author == author:
                self._records[i] = replace(r, redoable=False)
                changed.append(self._records[i])
        self._index[rec.id] = len(self._records)
        self._records.append(rec)
        return rec, changed

    def undo(self, author: str | None = None) -> EditRecord | None:
        """Deactivate the latest active edit (of ``author``); None when there is none."""
        for i in range(len(self._records) - 1, -1, -1):
            r = self._records[i]
            if r.active and (author is None or r.author == author):
                self._undo_seq += 1
                self._records[i] = replace(r, active=False, redoable=True, undo_seq=self._undo_seq)
                return self._records[i]
        return None

    def redo(self, author: str | None = None) -> EditRecord | None:
        """Reactivate the most recently undone, still redoable edit (of ``author``)."""
        best = -1
        for i, r in enumerate(self._records):
            if (
                r.redoable
                and (author is None or r.author == author)
                and (best < 0 or r.undo_seq > self._records[best].undo_seq)
            ):
                best = i
        if best < 0:
            return None
        r = self._records[best]
        self._records[best] = replace(r, active=True, redoable=False, undo_seq=0)
        return self._records[best]


class EditRaster:
    """The active edits painted on a spec: decision codes (uint8) and keep-out flags (bool)."""

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        self.codes: U8Array = np.zeros(spec.shape, dtype=np.uint8)
        self.keepout: BoolArray = np.zeros(spec.shape, dtype=np.bool_)
        self._windows: dict[int, Window] = {}

    @staticmethod
    def build(spec: GridSpec, records: list[EditRecord]) -> EditRaster:
        """Paint all active records in order (replay onto a new or grown map)."""
        r = EditRaster(spec)
        for rec in records:
            if rec.active:
                r.apply(rec)
        return r

    def _window_of(self, rec: EditRecord) -> Window:
        win = self._windows.get(rec.id)
        if win is None:
            try:
                check_bounds(rec.edit, self.spec)
                win = self.spec.window(rec.edit.bbox())
            except EditBoundsError:
                win = Window(0, 0, 0, 0)
            self._windows[rec.id] = win
        return win

    def _paint(self, edit: Edit, clip: Window | None) -> Window:
        try:
            win, mask = edit.rasterize(self.spec, clip)
        except EditBoundsError:
            return Window(0, 0, 0, 0)
        if win.empty:
            return win
        sl = win.slices
        a = edit.action
        if a == Action.KEEPOUT:
            self.keepout[sl][mask] = True
        elif a == Action.CLEAR:
            self.codes[sl][mask] = NONE
            self.keepout[sl][mask] = False
        else:
            self.codes[sl][mask] = _CODE[a]
        return win

    def apply(self, rec: EditRecord) -> Window:
        """Paint a new (latest) active edit; returns the window it touched."""
        self._window_of(rec)
        return self._paint(rec.edit, None)

    def repaint(self, window: Window, records: list[EditRecord]) -> Window:
        """Recompute ``window`` from scratch from the active records that overlap it."""
        if window.empty:
            return window
        sl = window.slices
        self.codes[sl] = NONE
        self.keepout[sl] = False
        for rec in records:
            if not rec.active:
                continue
            w = self._window_of(rec)
            if (
                w.ix1 <= window.ix0
                or w.ix0 >= window.ix1
                or w.iy1 <= window.iy0
                or w.iy0 >= window.iy1
            ):
                continue
            self._paint(rec.edit, window)
        return window

    def forget(self, edit_id: int) -> None:
        """Drop a record's cached window (its geometry was replaced)."""
        self._windows.pop(edit_id, None)

    def window_of(self, rec: EditRecord) -> Window:
        """The (clipped) window of a record's edit on this raster's spec."""
        return self._window_of(rec)

    def ros_values(self, window: Window | None = None) -> I8Array:
        """The edit layer as ROS int8: free 0, occupied 100, no decision and unknown -1."""
        c = self.codes if window is None else self.codes[window.slices]
        out = np.full(c.shape, -1, dtype=np.int8)
        out[c == FREE] = 0
        out[c == OCCUPIED] = 100
        return out
