"""Session: every map layer on one GridSpec, the merge, the costmap, the event stream, the store.

(About 1000 lines on purpose: :class:`Session` is one object whose updates share one lock and
one incremental state; what can stand alone lives beside it: events, store, settings, rehome.)

The session is the only thing that mutates map state; the simulator and the server drive one.

Construction::

    s = Session(spec, db="run.sqlite", costmap=CostmapParams(robot_radius=0.3))
    s = Session.open("run.sqlite")                 # restores the same augmented map bit for bit
    s = Session.open_or_create("run.sqlite", spec)  # open if the file holds a session, else create

``Session(spec, db=None, policy="default", costmap=CostmapParams(), merge_thresholds=(65, 25),
hmd_params=None, synchronous="FULL")``; with ``db=None`` nothing is persisted. The costmap
parameters (:class:`augmap.merge.costmap.CostmapParams`) default to nav2's.
``Session(spec, db=path)`` refuses a file that already holds a session (use ``Session.open``).

Layers (``layer(name, window=None) -> np.ndarray``, a copy, ``[iy, ix]``):

==============  =======  ===========================================================
``robot``       int8     the robot's SLAM map (ROS values)
``hmd``         int8     the headset's virtual-LiDAR layer (from its log-odds)
``edits``       int8     human decisions: 0 free, 100 occupied, -1 none or "unknown"
``objects``     int8     object footprints: 100 occupy, 0 free, -1 elsewhere
``dynamic``     int8     live obstacles (predicted people): 100, else -1
``augmented``   int8     the merge (see :mod:`augmap.merge.policy`)
``costmap``     uint8    nav2 costs (also ``costmap()``)
``keepout``     int8     keep-out mask, 100 / 0 (also ``keepout_mask()``)
``provenance``  uint8    :class:`augmap.merge.policy.Source` per cell (also ``provenance()``)
==============  =======  ===========================================================

Updates (each one SQLite transaction, committed before it returns, when a db is set; each
returns the :class:`ChangeEvent` list it emitted, except ``apply_edits`` which returns ids):

- ``set_robot_map(data_int8, spec=None)``: same spec: replaced (only changed cells recomputed);
  another spec (the map grew or moved): every layer is re-homed (HMD log-odds shifted, or
  resampled when the lattices differ), edits and objects re-rasterised from metres;
- ``set_hmd_layer(data_int8)``; ``add_hmd_observation(origins, endpoints, hits=None)`` (beams
  in map-frame metres, log-odds update of the HMD layer);
- ``apply_edits(edits, author="anonymous") -> list[int]``: edits as :class:`Edit` values,
  :class:`ParsedEdit`, JSON dicts or an EDITS.json document; validated all-or-nothing (an edit
  wholly outside the map is rejected naming its index); durable when the ids are returned;
- ``undo(author=None)``, ``redo(author=None)`` (global or per author; see
  :mod:`augmap.edits.log`): an :class:`EditChanges`, the events plus in ``records`` the edit
  record that changed; both empty when there was nothing to undo/redo;
- ``set_objects(objects)``: the whole current list of :class:`ObjectFootprint`;
- ``set_dynamic(cells_or_mask, ttl=1.0, source="default")``: replaces that source's live
  obstacles: a bool mask on the spec, (N, 2) int cells (ix, iy) or (N, 2) float map-frame metres;
  they expire after ``ttl`` seconds (checked on every call; ``expire()`` forces it). Dynamic
  obstacles are transient: they are not stored, and they are lethal in the costmap even where a
  human edit says free (the augmented map keeps the human decision);
- ``set_robot_pose(Pose2)``, ``set_hmd_pose(4x4 or Pose2)``: live state (events only, not stored);
- ``configure(policy=..., robot_radius=..., ...)``: change the policy, the merge thresholds or
  any costmap parameter by name; full recompute.

Events: ``ChangeEvent(version, layer, window, time)``; one update increments ``version`` once
and emits one event per layer it changed ("robot", "hmd", "edits", "objects", "dynamic",
"augmented", "costmap", "keepout", "robot_pose", "hmd_pose", and "spec" when the grid changed;
windows are in cells of the current spec, pose events have an empty window).
``subscribe(callback) -> unsubscribe``; callbacks run in the updating thread after the lock is
released. ``changes_since(version)`` returns the retained events after ``version``; when
``version`` is older than what is retained, one full-window event per layer at the current
version (a reconnecting client must refetch everything); the same when ``version`` is ahead of
the session (a client of an earlier run of a reopened session: transient updates such as poses
and dynamic obstacles are not stored, so versions restart from the last stored update).
``instance`` is a random id per Session object, to tell runs apart.

Reading: ``spec``, ``version``, ``costmap()``, ``keepout_mask()``, ``provenance()``,
``edits(include_undone=False) -> list[dict]`` (EDITS.json items with id, author, time, active),
``edit_records()``, ``edit_codes()`` (uint8 decisions 0 none / 1 free / 2 occupied / 3 unknown),
``objects()``, ``robot_pose``, ``hmd_pose``, ``settings()``.

Every method is thread-safe (one re-entrant lock). Updates recompute only their dirty window:
merge inside it, costmap inside it grown by the inflation radius.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.edits.log import EditLog, EditRaster, EditRecord
from augmap.edits.ops import (
    MAX_POINTS,
    Edit,
    ParsedEdit,
    check_inside,
    edit_bound,
    fill_polygon,
    parse_edit,
    parse_edits,
)
from augmap.errors import InputError, StateError
from augmap.geometry import Pose2, pose3_to_pose2
from augmap.grid.occupancy import (
    LogOddsParams,
    OccupancyLayer,
    int8_to_logodds,
    logodds_to_int8,
)
from augmap.grid.resample import lattice_offset, rehome_layer
from augmap.grid.spec import GridSpec, Window
from augmap.merge.costmap import (
    COSTMAP_PARAM_NAMES,
    CostmapParams,
    costmap_window,
    merge_costmap,
)
from augmap.merge.objects import ObjectFootprint
from augmap.merge.policy import Layers, MergeThresholds, Policy, merge_into
from augmap.session.events import LAYERS, ChangeEvent, EditChanges, EventStream
from augmap.session.settings import SessionSettings, check_spec
from augmap.session.store import Store
from augmap.typing import BoolArray, I8Array, U8Array

HMD_COMPACT_MIN = 1 << 20  # HMD patches (bytes) kept before they are folded into a snapshot
HMD_P_MIN = 0.001  # int8 0 / 100 -> log-odds that convert back to exactly 0 / 100
EMPTY = Window(0, 0, 0, 0)

_STATE = (
    "_spec",
    "_settings",
    "_robot",
    "_hmd",
    "_hmd_i8",
    "_raster",
    "_obj",
    "_obj_keep",
    "_dyn",
    "_dyn_obs",
    "_dyn_entries",
    "_keep",
    "_aug",
    "_prov",
    "_cost",
)


@dataclass
class _Dynamic:
    cells: npt.NDArray[np.int64]  # (N, 2) ix, iy on the current spec
    expires: float
    window: Window


def _check_layer(data: npt.ArrayLike, spec: GridSpec, what: str) -> I8Array:
    a = np.asarray(data)
    if a.shape != spec.shape:
        raise InputError(
            f"{what}: shape {a.shape} does not match the spec {spec.shape} (height, width)"
        )
    if a.dtype != np.int8:
        if not np.issubdtype(a.dtype, np.integer):
            raise InputError(f"{what}: expected int8 ROS values, got dtype {a.dtype}")
        if a.size and (a.min() < -1 or a.max() > 100):
            raise InputError(f"{what}: values must be -1 or 0..100, got {a.min()}..{a.max()}")
        a = a.astype(np.int8)
    return np.ascontiguousarray(a)


def _diff_window(a: npt.NDArray[Any], b: npt.NDArray[Any]) -> Window:
    d = a != b
    rows = np.flatnonzero(d.any(axis=1))
    if len(rows) == 0:
        return EMPTY
    cols = np.flatnonzero(d[rows[0] : rows[-1] + 1].any(axis=0))
    return Window(int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


class Session:
    """All layers of one map, the merge, the costmap, change events and persistence."""

    def __init__(
        self,
        spec: GridSpec,
        db: str | Path | None = None,
        policy: str = "default",
        costmap: CostmapParams | None = None,
        merge_thresholds: tuple[int, int] = (65, 25),
        hmd_params: LogOddsParams | None = None,
        synchronous: str = "FULL",
    ) -> None:
        settings = SessionSettings(
            Policy.parse(policy),
            costmap if costmap is not None else CostmapParams(),
            MergeThresholds(*merge_thresholds),
            hmd_params or LogOddsParams(),
        )
        check_spec(spec)
        store = Store.create(db, spec, settings.to_json(), synchronous) if db is not None else None
        self._init(spec, settings, store)
        self._full_recompute()

    def _init(self, spec: GridSpec, settings: SessionSettings, store: Store | None) -> None:
        self._lock = threading.RLock()
        self._spec = spec
        self._settings = settings
        self._store = store
        self._robot: I8Array = np.full(spec.shape, -1, dtype=np.int8)
        self._hmd = OccupancyLayer(spec, settings.hmd_params)
        self._hmd_i8: I8Array = np.full(spec.shape, -1, dtype=np.int8)
        self._log = EditLog()
        self._raster = EditRaster(spec)
        self._placed: dict[int, Edit] = {}  # edit id -> geometry painted instead (pose graph)
        self._objects: list[ObjectFootprint] = []
        self._obj: I8Array = np.full(spec.shape, -1, dtype=np.int8)
        self._obj_keep: BoolArray = np.zeros(spec.shape, dtype=np.bool_)
        self._dyn: I8Array = np.full(spec.shape, -1, dtype=np.int8)
        self._dyn_obs: BoolArray = np.zeros(spec.shape, dtype=np.bool_)
        self._dyn_entries: dict[str, _Dynamic] = {}
        self._keep: BoolArray = np.zeros(spec.shape, dtype=np.bool_)
        self._aug: I8Array = np.full(spec.shape, -1, dtype=np.int8)
        self._prov: U8Array = np.zeros(spec.shape, dtype=np.uint8)
        self._cost: U8Array = np.zeros(spec.shape, dtype=np.uint8)
        self._stream = EventStream()
        self.instance = uuid.uuid4().hex
        self.robot_pose: Pose2 | None = None
        self.hmd_pose: Pose2 | None = None
        self.hmd_pose3: npt.NDArray[np.float64] | None = None

    def _snapshot(self, copy_arrays: bool = False) -> dict[str, Any]:
        """The map state, to put back if an update fails before it is committed."""
        snap = {k: getattr(self, k) for k in _STATE}
        if copy_arrays:
            for k in ("_aug", "_prov", "_keep", "_dyn_obs", "_cost"):
                snap[k] = snap[k].copy()
        return snap

    def _restore(self, snap: dict[str, Any]) -> None:
        for k, v in snap.items():
            setattr(self, k, v)

    # ------------------------------------------------------------------------------------------
    # opening
    # ------------------------------------------------------------------------------------------
    @classmethod
    def open(cls, db_path: str | Path, synchronous: str = "FULL") -> Session:
        """Restore a session from its database (the same augmented map, bit for bit)."""
        store = Store.open(db_path, synchronous)
        c, store.contents = store.contents, None
        try:
            assert c is not None and c.spec is not None and c.settings is not None
            spec = c.spec
            self = cls.__new__(cls)
            self._init(spec, c.settings, store)
            if c.robot is not None:
                self._robot = c.robot
            if c.hmd is not None:
                self._hmd.logodds = c.hmd
            for win, patch in c.patches:
                self._hmd.logodds[win.slices] = patch
            self._hmd_i8 = logodds_to_int8(self._hmd.logodds)
            self._log = EditLog(c.edits)
            self._raster = EditRaster.build(spec, self._log.records)
            self._objects = list(c.objects)
            self._paint_objects(spec.full_window())
            self._stream.version = c.version
            self._full_recompute()
        except BaseException:
            store.close()
            raise
        return self

    def storage_status(self) -> dict[str, Any]:
        """Whether updates can be stored: ``{"state": "ok" | "full" | "read-only" | ...}``
        (see :meth:`augmap.session.store.Store.status`); "memory" without a database."""
        with self._lock:
            if self._store is None:
                return {"state": "memory"}
            return self._store.status()

    @classmethod
    def open_or_create(cls, db_path: str | Path, spec: GridSpec, **kwargs: Any) -> Session:
        """Open ``db_path`` if it holds a session, else create one on ``spec`` with ``kwargs``."""
        p = Path(db_path)
        if p.is_file() and p.stat().st_size > 0:
            return cls.open(p)
        return cls(spec, db=p, **kwargs)

    def close(self) -> None:
        """Close the database (the session stays readable in memory)."""
        with self._lock:
            if self._store is not None:
                self._store.close()
                self._store = None

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------
    # reading
    # ------------------------------------------------------------------------------------------
    @property
    def spec(self) -> GridSpec:
        """The grid every layer lives on."""
        return self._spec

    @property
    def version(self) -> int:
        """The version of the last update (one per update, stored ones survive a restart)."""
        return self._stream.version

    @property
    def db_path(self) -> Path | None:
        """The database file, or None for a session in memory."""
        return None if self._store is None else self._store.path

    @property
    def costmap_params(self) -> CostmapParams:
        """The parameters the session's costmap is built with."""
        return self._settings.costmap

    def settings(self) -> dict[str, Any]:
        """The stored settings as JSON (policy, thresholds, costmap parameters, HMD log-odds)."""
        return self._settings.to_json()

    def layer(self, name: str, window: Window | None = None) -> npt.NDArray[Any]:
        """A copy of a layer (see the table in the module docstring), optionally one window."""
        self._expire_and_notify()
        with self._lock:
            arr: npt.NDArray[Any]
            if name == "robot":
                arr = self._robot
            elif name == "hmd":
                arr = self._hmd_i8
            elif name == "edits":
                arr = self._raster.ros_values()
            elif name == "objects":
                arr = self._obj
            elif name == "dynamic":
                arr = self._dyn
            elif name == "augmented":
                arr = self._aug
            elif name == "costmap":
                arr = self._cost
            elif name == "keepout":
                arr = np.where(self._keep, np.int8(100), np.int8(0)).astype(np.int8)
            elif name == "provenance":
                arr = self._prov
            else:
                raise InputError(f"unknown layer {name!r} (expected one of {', '.join(LAYERS)})")
            return (arr if window is None else arr[window.slices]).copy()

    def costmap(self, window: Window | None = None) -> U8Array:
        """The nav2 costmap (uint8), or the part in ``window``."""
        return self.layer("costmap", window)

    def keepout_mask(self, window: Window | None = None) -> I8Array:
        """The keep-out mask (int8 100 / 0), or the part in ``window``."""
        return self.layer("keepout", window)

    def provenance(self, window: Window | None = None) -> U8Array:
        """Which source decided each cell (uint8 :class:`augmap.merge.policy.Source`)."""
        return self.layer("provenance", window)

    def hmd_logodds(self) -> npt.NDArray[np.float32]:
        """A copy of the HMD layer's log-odds (float32)."""
        with self._lock:
            return self._hmd.logodds.copy()

    def edit_codes(self, window: Window | None = None) -> U8Array:
        """The human decisions as merge codes (uint8: 0 none, 1 free, 2 occupied, 3 unknown);
        unlike the int8 ``edits`` layer it tells "no decision" from "decided unknown"."""
        with self._lock:
            c = self._raster.codes
            return (c if window is None else c[window.slices]).copy()

    def edit_records(self) -> list[EditRecord]:
        """Every edit record of the log, in order."""
        with self._lock:
            return self._log.records

    def edits(self, include_undone: bool = False) -> list[dict[str, Any]]:
        """The edit log in EDITS.json form (with id, author, time, active)."""
        with self._lock:
            return [r.to_json() for r in self._log.records if include_undone or r.active]

    def objects(self) -> list[ObjectFootprint]:
        """The current object footprints."""
        with self._lock:
            return list(self._objects)

    # ------------------------------------------------------------------------------------------
    # events
    # ------------------------------------------------------------------------------------------
    def subscribe(self, callback: Callable[[ChangeEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` for every future event; returns the unsubscribe function."""
        return self._stream.subscribe(callback)

    def changes_since(self, version: int) -> list[ChangeEvent]:
        """Events after ``version`` (or a full refresh when they are no longer retained)."""
        with self._lock:
            return self._stream.changes_since(version, self._spec.full_window())

    def _emit(self, changes: Iterable[tuple[str, Window]]) -> list[ChangeEvent]:
        """Record one version's events (under the lock); notify later with _notify."""
        return self._stream.emit(changes)

    def _notify(self, events: list[ChangeEvent]) -> list[ChangeEvent]:
        return self._stream.notify(events)

    # ------------------------------------------------------------------------------------------
    # recomputation
    # ------------------------------------------------------------------------------------------
    def _layers(self) -> Layers:
        return Layers(self._robot, self._hmd_i8, self._raster.codes, self._obj, self._dyn)

    def _full_recompute(self) -> None:
        self._keep = self._raster.keepout | self._obj_keep
        self._dyn_obs = self._dyn == 100
        self._cost = merge_costmap(
            self._spec,
            self._aug,
            self._prov,
            self._layers(),
            self._settings.policy,
            self._settings.thresholds,
            self._settings.costmap,
            keepout=self._keep,
            obstacles=self._dyn_obs,
        )

    def _recompute(self, window: Window) -> list[tuple[str, Window]]:
        """Merge + costmap inside ``window``; returns the augmented and costmap windows."""
        if window.empty:
            return []
        sl = window.slices
        self._keep[sl] = self._raster.keepout[sl] | self._obj_keep[sl]
        merge_into(
            self._aug,
            self._prov,
            window,
            self._layers(),
            self._settings.policy,
            self._settings.thresholds,
        )
        cwin = costmap_window(
            self._aug,
            self._spec,
            window,
            self._cost,
            self._settings.costmap,
            keepout=self._keep,
            obstacles=self._dyn_obs,
        )
        return [("augmented", window), ("costmap", cwin)]

    def _save_version(self, cur: Any) -> None:
        Store.put_meta(cur, "version", self._stream.version + 1)

    # ------------------------------------------------------------------------------------------
    # robot map
    # ------------------------------------------------------------------------------------------
    def set_robot_map(self, data: npt.ArrayLike, spec: GridSpec | None = None) -> list[ChangeEvent]:
        """Replace the robot layer; a different ``spec`` re-homes every layer onto it."""
        self._expire_and_notify()
        with self._lock:
            new_spec = check_spec(spec, "robot map") if spec is not None else self._spec
            arr = _check_layer(data, new_spec, "robot map")
            if new_spec != self._spec:
                events = self._rehome(new_spec, arr)
            else:
                win = _diff_window(self._robot, arr)
                if self._store is not None:
                    with self._store.tx() as cur:
                        Store.put_layer(cur, "robot", self._spec, arr)
                        self._save_version(cur)
                self._robot = arr.copy()
                changes = (
                    [("robot", win), *self._recompute(win)] if not win.empty else [("robot", win)]
                )
                events = self._emit(changes)
        return self._notify(events)

    def _rehome(self, spec: GridSpec, robot: I8Array) -> list[ChangeEvent]:
        old = self._spec
        offset = lattice_offset(old, spec)
        hmd = rehome_layer(self._hmd.logodds, old, spec, 0.0).astype(np.float32)
        # the whole new state is computed first; it is committed only once nothing can fail,
        # and put back as it was when anything does (all or nothing)
        saved = self._snapshot()
        try:
            self._rehome_state(spec, robot, hmd, offset)
            if self._store is not None:
                with self._store.tx() as cur:
                    Store.put_meta(cur, "spec", spec.to_dict())
                    Store.put_layer(cur, "robot", spec, robot)
                    self._store.put_hmd_snapshot(cur, spec, hmd)
                    self._save_version(cur)
        except BaseException:
            self._restore(saved)
            raise
        full = spec.full_window()
        return self._emit([("spec", full), *((name, full) for name in LAYERS)])

    def _rehome_state(
        self,
        spec: GridSpec,
        robot: I8Array,
        hmd: npt.NDArray[np.float32],
        offset: tuple[int, int] | None,
    ) -> None:
        # dynamic cells follow the lattice when it is shared, else they are dropped
        entries: dict[str, _Dynamic] = {}
        if offset is not None:
            dx, dy = offset
            for k, e in self._dyn_entries.items():
                c = e.cells + np.array([dx, dy], dtype=np.int64)
                c = c[spec.contains(c)]
                entries[k] = _Dynamic(c, e.expires, _cells_window(c))
        self._spec = spec
        self._robot = robot.copy()
        self._hmd = OccupancyLayer(spec, self._settings.hmd_params, hmd)
        self._hmd_i8 = logodds_to_int8(self._hmd.logodds)
        self._raster = EditRaster.build(spec, self._painted_records())
        self._obj = np.full(spec.shape, -1, dtype=np.int8)
        self._obj_keep = np.zeros(spec.shape, dtype=np.bool_)
        self._paint_objects(spec.full_window())
        self._dyn = np.full(spec.shape, -1, dtype=np.int8)
        self._dyn_entries = entries
        for e in entries.values():
            if len(e.cells):
                self._dyn[e.cells[:, 1], e.cells[:, 0]] = 100
        self._keep = np.zeros(spec.shape, dtype=np.bool_)
        self._aug = np.full(spec.shape, -1, dtype=np.int8)
        self._prov = np.zeros(spec.shape, dtype=np.uint8)
        self._full_recompute()

    # ------------------------------------------------------------------------------------------
    # HMD
    # ------------------------------------------------------------------------------------------
    def set_hmd_layer(self, data: npt.ArrayLike) -> list[ChangeEvent]:
        """Replace the HMD layer with an int8 grid on the session's spec."""
        self._expire_and_notify()
        with self._lock:
            arr = _check_layer(data, self._spec, "hmd layer")
            logodds = int8_to_logodds(arr, HMD_P_MIN, 1.0 - HMD_P_MIN).astype(np.float32)
            if self._store is not None:
                with self._store.tx() as cur:
                    self._store.put_hmd_snapshot(cur, self._spec, logodds)
                    self._save_version(cur)
            new_i8 = logodds_to_int8(logodds)
            win = _diff_window(self._hmd_i8, new_i8)
            self._hmd.logodds = logodds
            self._hmd_i8 = new_i8
            events = self._emit([("hmd", win), *self._recompute(win)])
        return self._notify(events)

    def add_hmd_observation(
        self,
        origins: npt.ArrayLike,
        endpoints: npt.ArrayLike,
        hits: npt.ArrayLike | None = None,
    ) -> list[ChangeEvent]:
        """Insert HMD virtual-LiDAR beams (map-frame metres) into the HMD log-odds layer.

        Args:
            origins: (2,) or (N, 2) beam origins (the wearer's position projected on the floor).
            endpoints: (N, 2) beam ends (obstacle points, or range ends).
            hits: (N,) bool, False where the beam found no obstacle (clears only).
        """
        self._expire_and_notify()
        ends = np.asarray(endpoints, dtype=np.float64).reshape(-1, 2)
        org = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
        if org.shape[0] not in (1, ends.shape[0]):
            raise InputError(
                f"origins must be (2,) or (N, 2) with N = {ends.shape[0]}, got {org.shape}"
            )
        with self._lock:
            pts = np.concatenate([org, ends])
            pts = pts[np.isfinite(pts).all(axis=1)]
            if len(pts) == 0:
                return []
            bx0, by0, bx1, by1 = edit_bound(self._spec)
            far = (pts[:, 0] < bx0) | (pts[:, 0] > bx1) | (pts[:, 1] < by0) | (pts[:, 1] > by1)
            if far.any():
                raise InputError(
                    f"hmd observation: {int(far.sum())} beam point(s) lie beyond the map's "
                    f"bound (x {bx0:.6g}..{bx1:.6g}, y {by0:.6g}..{by1:.6g} m)"
                )
            # one cell of margin: a beam ending exactly on a cell edge may touch the next cell
            pad = self._spec.resolution
            win = self._spec.window(
                (
                    float(pts[:, 0].min()) - pad,
                    float(pts[:, 1].min()) - pad,
                    float(pts[:, 0].max()) + pad,
                    float(pts[:, 1].max()) + pad,
                )
            )
            if win.empty:
                return []
            before = self._hmd.logodds[win.slices].copy()
            self._hmd.update_beams(org, ends, hits)
            patch = self._hmd.logodds[win.slices]
            if self._store is not None:
                try:
                    with self._store.tx() as cur:
                        if self._store.hmd_patch_bytes > max(
                            HMD_COMPACT_MIN, self._hmd.logodds.nbytes // 4
                        ):
                            self._store.put_hmd_snapshot(cur, self._spec, self._hmd.logodds)
                        else:
                            self._store.add_hmd_patch(cur, win, patch)
                        self._save_version(cur)
                except BaseException:
                    self._hmd.logodds[win.slices] = before
                    raise
            self._hmd_i8[win.slices] = logodds_to_int8(patch)
            events = self._emit([("hmd", win), *self._recompute(win)])
        return self._notify(events)

    # ------------------------------------------------------------------------------------------
    # edits
    # ------------------------------------------------------------------------------------------
    def _coerce_edits(self, edits: Any, author: str) -> list[tuple[Edit, str]]:
        if isinstance(edits, dict):
            parsed: list[Any] = parse_edits(edits)
        elif isinstance(edits, Edit | ParsedEdit):
            parsed = [edits]
        else:
            parsed = list(edits)
        out: list[tuple[Edit, str]] = []
        for i, item in enumerate(parsed):
            if isinstance(item, dict):
                item = parse_edit(item, i)
            if isinstance(item, ParsedEdit):
                out.append((item.edit, item.author or author))
            elif isinstance(item, Edit):
                out.append((item, author))
            else:
                raise InputError(f"edits[{i}]: expected an edit, got {type(item).__name__}")
        return out

    def apply_edits(self, edits: Any, author: str = "anonymous") -> list[int]:
        """Accept edits (all or none); returns their ids once they are durable."""
        if not isinstance(author, str) or not author:
            raise InputError(f"author must be a non-empty string, got {author!r}")
        self._expire_and_notify()
        items = self._coerce_edits(edits, author)
        if not items:
            return []
        with self._lock:
            for i, (e, _) in enumerate(items):
                check_inside(e, self._spec, f"edits[{i}]")
            saved = self._log.records
            new: list[EditRecord] = []
            changed: dict[int, EditRecord] = {}
            now = time.time()
            for e, a in items:
                rec, ended = self._log.append(e, a, now)
                new.append(rec)
                changed.update({r.id: r for r in ended})
            if self._store is not None:
                try:
                    with self._store.tx() as cur:
                        for r in [*changed.values(), *new]:
                            Store.put_edit(cur, r)
                        self._save_version(cur)
                except BaseException:
                    self._log = EditLog(saved)
                    raise
            win = EMPTY
            for r in new:
                win = win.union(self._raster.apply(r))
            events = self._emit([("edits", win), ("keepout", win), *self._recompute(win)])
        self._notify(events)
        return [r.id for r in new]

    def _undo_redo(self, redo: bool, author: str | None) -> EditChanges:
        self._expire_and_notify()
        with self._lock:
            saved = self._log.records
            rec = self._log.redo(author) if redo else self._log.undo(author)
            if rec is None:
                return EditChanges()
            if self._store is not None:
                try:
                    with self._store.tx() as cur:
                        Store.put_edit(cur, rec)
                        self._save_version(cur)
                except BaseException:
                    self._log = EditLog(saved)
                    raise
            win = self._raster.window_of(self._painted(rec))
            self._raster.repaint(win, self._painted_records())
            events = self._emit([("edits", win), ("keepout", win), *self._recompute(win)])
        return EditChanges(self._notify(events), (rec,))

    def _painted(self, rec: EditRecord) -> EditRecord:
        e = self._placed.get(rec.id)
        return rec if e is None else dataclasses.replace(rec, edit=e)

    def _painted_records(self) -> list[EditRecord]:
        return [self._painted(r) for r in self._log.records]

    def place_edits(self, placed: dict[int, Edit]) -> list[ChangeEvent]:
        """Paint edits at new geometry (edits riding the pose graph, see augmap.link.anchors).

        The edit log keeps each edit as accepted (map frame at the time); only what is painted
        changes. Placements are live state: not stored, gone when the session is reopened.
        """
        with self._lock:
            win = EMPTY
            for eid, e in placed.items():
                try:
                    rec = self._log.get(int(eid))
                except KeyError:
                    raise InputError(f"place_edits: no edit with id {eid}") from None
                win = win.union(self._raster.window_of(self._painted(rec)))
                self._placed[rec.id] = e
                self._raster.forget(rec.id)
                win = win.union(self._raster.window_of(self._painted(rec)))
            if win.empty:
                return []
            self._raster.repaint(win, self._painted_records())
            events = self._emit([("edits", win), ("keepout", win), *self._recompute(win)])
        return self._notify(events)

    def placed_edits(self) -> dict[int, Edit]:
        """The edits painted elsewhere than accepted (id -> geometry)."""
        with self._lock:
            return dict(self._placed)

    def undo(self, author: str | None = None) -> EditChanges:
        """Undo the latest active edit (of ``author``): the events, and in ``records`` the
        undone edit's record (both empty when there is nothing to undo)."""
        return self._undo_redo(False, author)

    def redo(self, author: str | None = None) -> EditChanges:
        """Redo the latest undone edit (of ``author``) still redoable: the events, and in
        ``records`` the redone edit's record (both empty when there is none)."""
        return self._undo_redo(True, author)

    # ------------------------------------------------------------------------------------------
    # objects
    # ------------------------------------------------------------------------------------------
    def _paint_objects(self, window: Window) -> None:
        if window.empty:
            return
        sl = window.slices
        self._obj[sl] = -1
        self._obj_keep[sl] = False
        for o in self._objects:
            if o.action == "ignore" or not self._in_bound(o):
                continue
            ow = self._spec.window(o.bbox())
            clip = ow.intersect(window)
            if clip.empty:
                continue
            g = self._spec.world_to_grid(np.asarray(o.polygon)) - np.array([clip.ix0, clip.iy0])
            mask = fill_polygon(g, clip.width, clip.height)
            if o.action == "keepout":
                self._obj_keep[clip.slices][mask] = True
            else:
                self._obj[clip.slices][mask] = 100 if o.action == "occupy" else 0

    def _in_bound(self, o: ObjectFootprint) -> bool:
        """Whether a footprint lies within the edit bound of the grid (else it draws nothing)."""
        x0, y0, x1, y1 = o.bbox()
        bx0, by0, bx1, by1 = edit_bound(self._spec)
        return x0 >= bx0 and y0 >= by0 and x1 <= bx1 and y1 <= by1

    def set_objects(self, objects: Sequence[ObjectFootprint | dict[str, Any]]) -> list[ChangeEvent]:
        """Replace the object list (footprints in map-frame metres)."""
        self._expire_and_notify()
        objs = [
            o if isinstance(o, ObjectFootprint) else ObjectFootprint.from_json(o) for o in objects
        ]
        with self._lock:
            for i, o in enumerate(objs):
                if len(o.polygon) > MAX_POINTS:
                    raise InputError(
                        f"objects[{i}] {o.id!r}: {len(o.polygon)} vertices, more than {MAX_POINTS}"
                    )
                if not self._in_bound(o):
                    bx0, by0, bx1, by1 = edit_bound(self._spec)
                    raise InputError(
                        f"objects[{i}] {o.id!r}: the footprint reaches beyond the map's bound "
                        f"(x {bx0:.6g}..{bx1:.6g}, y {by0:.6g}..{by1:.6g} m)"
                    )
            old = set(self._objects)
            new = set(objs)
            win = EMPTY
            for o in old ^ new:
                if self._in_bound(o):
                    win = win.union(self._spec.window(o.bbox()))
            if self._store is not None:
                with self._store.tx() as cur:
                    Store.put_objects(cur, [o.to_json() for o in objs])
                    self._save_version(cur)
            self._objects = objs
            self._paint_objects(win)
            events = self._emit([("objects", win), ("keepout", win), *self._recompute(win)])
        return self._notify(events)

    # ------------------------------------------------------------------------------------------
    # dynamic obstacles
    # ------------------------------------------------------------------------------------------
    def set_dynamic(
        self,
        cells_or_mask: npt.ArrayLike,
        ttl: float = 1.0,
        source: str = "default",
        now: float | None = None,
    ) -> list[ChangeEvent]:
        """Replace ``source``'s live obstacles for ``ttl`` seconds (see the module docstring)."""
        if not (math.isfinite(ttl) and ttl > 0):
            raise InputError(f"ttl must be a positive number of seconds, got {ttl!r}")
        t = time.time() if now is None else float(now)
        a = np.asarray(cells_or_mask)
        with self._lock:
            if a.dtype == np.bool_ and a.shape == self._spec.shape:
                iy, ix = np.nonzero(a)
                cells = np.stack([ix, iy], axis=1).astype(np.int64)
            elif a.size == 0:
                cells = np.zeros((0, 2), dtype=np.int64)
            elif a.ndim == 2 and a.shape[1] == 2:
                if np.issubdtype(a.dtype, np.integer):
                    cells = a.astype(np.int64)
                elif np.issubdtype(a.dtype, np.floating):
                    if not np.isfinite(a).all():
                        raise InputError("dynamic obstacle points must be finite")
                    cells = self._spec.world_to_cell(a)
                else:
                    raise InputError(f"dynamic cells: unsupported dtype {a.dtype}")
                cells = cells[self._spec.contains(cells)]
            else:
                raise InputError(
                    f"dynamic obstacles: expected a bool mask of shape {self._spec.shape}, "
                    f"or (N, 2) cells or points, got shape {a.shape} dtype {a.dtype}"
                )
            entry = _Dynamic(cells, t + ttl, _cells_window(cells))
            old = self._dyn_entries.get(source)
            win = entry.window if old is None else old.window.union(entry.window)
            self._dyn_entries[source] = entry
            events = self._emit(self._repaint_dynamic(win))
        return self._notify(events)

    def _repaint_dynamic(self, win: Window) -> list[tuple[str, Window]]:
        if win.empty:
            return [("dynamic", win)]
        self._dyn[win.slices] = -1
        for e in self._dyn_entries.values():
            if len(e.cells) and e.window.overlaps(win):
                self._dyn[e.cells[:, 1], e.cells[:, 0]] = 100
        self._dyn_obs[win.slices] = self._dyn[win.slices] == 100
        return [("dynamic", win), *self._recompute(win)]

    def expire(self, now: float | None = None) -> list[ChangeEvent]:
        """Drop dynamic obstacles whose time to live has passed."""
        t = time.time() if now is None else float(now)
        with self._lock:
            gone = [k for k, e in self._dyn_entries.items() if e.expires <= t]
            if not gone:
                return []
            win = EMPTY
            for k in gone:
                win = win.union(self._dyn_entries.pop(k).window)
            events = self._emit(self._repaint_dynamic(win))
        return self._notify(events)

    def _expire_and_notify(self) -> None:
        if self._dyn_entries:
            self.expire()

    # ------------------------------------------------------------------------------------------
    # poses and settings
    # ------------------------------------------------------------------------------------------
    def set_robot_pose(self, pose: Pose2) -> list[ChangeEvent]:
        """Set the robot's live pose (an event; not stored)."""
        with self._lock:
            self.robot_pose = pose
            events = self._emit([("robot_pose", EMPTY)])
        return self._notify(events)

    def set_hmd_pose(self, pose: Pose2 | npt.ArrayLike) -> list[ChangeEvent]:
        """The headset pose in the map frame: a Pose2 or a 4x4 map<-hmd matrix (REP 103)."""
        with self._lock:
            if isinstance(pose, Pose2):
                self.hmd_pose = pose
                self.hmd_pose3 = None
            else:
                m = np.asarray(pose, dtype=np.float64)
                if m.shape != (4, 4) or not np.isfinite(m).all():
                    raise InputError(
                        f"hmd pose must be a Pose2 or a finite 4x4 matrix, got shape {m.shape}"
                    )
                self.hmd_pose3 = m.copy()
                self.hmd_pose = pose3_to_pose2(m)
            events = self._emit([("hmd_pose", EMPTY)])
        return self._notify(events)

    def configure(self, **kwargs: Any) -> list[ChangeEvent]:
        """Change ``policy``, ``merge_thresholds`` or any :class:`CostmapParams` field by name
        (``robot_radius=0.3``, ...); recomputes the whole map."""
        allowed = {"policy", "merge_thresholds", *COSTMAP_PARAM_NAMES}
        bad = set(kwargs) - allowed
        if bad:
            raise InputError(
                f"unknown setting(s) {', '.join(sorted(bad))} "
                f"(expected {', '.join(sorted(allowed))})"
            )
        with self._lock:
            d = self._settings.to_json()
            d.update(
                {k: (Policy.parse(v).value if k == "policy" else v) for k, v in kwargs.items()}
            )
            try:
                new = SessionSettings.from_json(d)
            except (TypeError, ValueError, IndexError) as e:
                raise InputError(f"settings: {e}") from None
            saved = self._snapshot(copy_arrays=True)
            try:
                self._settings = new
                self._full_recompute()
                if self._store is not None:
                    with self._store.tx() as cur:
                        Store.put_meta(cur, "settings", new.to_json())
                        self._save_version(cur)
            except BaseException:
                self._restore(saved)
                raise
            full = self._spec.full_window()
            events = self._emit([("augmented", full), ("costmap", full)])
        return self._notify(events)

    # ------------------------------------------------------------------------------------------
    def check_consistency(self) -> None:
        """Raise StateError when the incremental state differs from a full recomputation."""
        with self._lock:
            aug = self._aug.copy()
            prov = self._prov.copy()
            cost = self._cost.copy()
            self._full_recompute()
            if not (
                np.array_equal(aug, self._aug)
                and np.array_equal(prov, self._prov)
                and np.array_equal(cost, self._cost)
            ):
                raise StateError("incremental map state differs from a full recomputation")


def _cells_window(cells: npt.NDArray[np.int64]) -> Window:
    if len(cells) == 0:
        return EMPTY
    return Window(
        int(cells[:, 0].min()),
        int(cells[:, 1].min()),
        int(cells[:, 0].max()) + 1,
        int(cells[:, 1].max()) + 1,
    )
