"""SQLite persistence of a session: spec, settings, robot map, HMD layer, edit log, objects.

One database file per session, in WAL mode with ``synchronous=FULL``: every accepted update is
one transaction, committed before the update returns, so an acknowledged edit survives a kill -9
(or a power cut) at any later moment. Tables:

``meta(key, value)``
    ``schema_version``, ``spec`` (GridSpec JSON), ``settings`` (JSON), ``version`` (the event
    counter), ``created``.
``edits(id, author, time, body, active, redoable, undo_seq)``
    the edit log; ``body`` is the edit's JSON form (floats round-trip exactly).
``layers(name, spec, dtype, shape, data)``
    zlib-compressed snapshots: ``robot`` (int8) and ``hmd`` (float32 log-odds).
``hmd_patches(seq, ix0, iy0, ix1, iy1, data)``
    log-odds windows written since the last ``hmd`` snapshot, replayed in order on open;
    compacted into a snapshot when they outgrow it.
``objects(pos, id, class_name, polygon, action)``
    the current object footprints.

The schema carries a version; a database written by a newer augmap is refused with a clear
message instead of being misread.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.edits.log import EditRecord
from augmap.edits.ops import parse_edit
from augmap.errors import InputError, StateError
from augmap.grid.spec import GridSpec, Window

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS edits (
    id INTEGER PRIMARY KEY, author TEXT NOT NULL, time REAL NOT NULL, body TEXT NOT NULL,
    active INTEGER NOT NULL, redoable INTEGER NOT NULL, undo_seq INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS layers (
    name TEXT PRIMARY KEY, spec TEXT NOT NULL, dtype TEXT NOT NULL, shape TEXT NOT NULL,
    data BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS hmd_patches (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, ix0 INTEGER NOT NULL, iy0 INTEGER NOT NULL,
    ix1 INTEGER NOT NULL, iy1 INTEGER NOT NULL, data BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS objects (
    pos INTEGER PRIMARY KEY, id TEXT NOT NULL, class_name TEXT NOT NULL, polygon TEXT NOT NULL,
    action TEXT NOT NULL);
"""


def pack(arr: npt.NDArray[Any]) -> bytes:
    return zlib.compress(np.ascontiguousarray(arr).tobytes(), 1)


def unpack(blob: bytes, dtype: str, shape: tuple[int, ...]) -> npt.NDArray[Any]:
    return np.frombuffer(zlib.decompress(blob), dtype=np.dtype(dtype)).reshape(shape).copy()


class Store:
    """A session database. Use :meth:`create` or :meth:`open`; writes go through :meth:`tx`."""

    def __init__(self, path: Path, conn: sqlite3.Connection) -> None:
        self.path = path
        self._conn = conn
        self._lock = threading.RLock()
        self.hmd_patch_bytes = 0

    # -- opening --------------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path, synchronous: str) -> sqlite3.Connection:
        if synchronous.upper() not in ("FULL", "NORMAL", "EXTRA"):
            raise InputError(f"synchronous must be FULL, NORMAL or EXTRA, got {synchronous!r}")
        try:
            conn = sqlite3.connect(
                str(path), isolation_level=None, check_same_thread=False, timeout=30.0
            )
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute(f"PRAGMA synchronous={synchronous.upper()}")
            conn.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as e:
            raise InputError(f"{path}: not a usable SQLite database ({e})") from e
        return conn

    @staticmethod
    def create(
        path: str | Path, spec: GridSpec, settings: dict[str, Any], synchronous: str = "FULL"
    ) -> Store:
        """A new database at ``path`` (refuses one that already holds a session)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        conn = Store._connect(p, synchronous)
        try:
            has = conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table' AND name='meta'"
            ).fetchone()
            if has and conn.execute("SELECT 1 FROM meta WHERE key='schema_version'").fetchone():
                raise StateError(
                    f"{p} already holds a session: open it with Session.open({str(p)!r})"
                )
            store = Store(p, conn)
            with store.tx() as cur:
                for stmt in _SCHEMA.strip().split(";"):
                    if stmt.strip():
                        cur.execute(stmt)
                store.put_meta(cur, "schema_version", SCHEMA_VERSION)
                store.put_meta(cur, "spec", spec.to_dict())
                store.put_meta(cur, "settings", settings)
                store.put_meta(cur, "version", 0)
                store.put_meta(cur, "created", time.time())
        except BaseException:
            conn.close()
            raise
        return store

    @staticmethod
    def open(path: str | Path, synchronous: str = "FULL") -> Store:
        """An existing database; refuses a missing file, a non-session or a newer schema."""
        p = Path(path)
        if not p.is_file():
            raise InputError(f"{p}: no such session database")
        conn = Store._connect(p, synchronous)
        try:
            row = conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table' AND name='meta'"
            ).fetchone()
            if row is None:
                raise InputError(f"{p}: not an augmap session database (no 'meta' table)")
            v = conn.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if v is None:
                raise InputError(f"{p}: not an augmap session database (no schema_version)")
            version = int(json.loads(v[0]))
            if version > SCHEMA_VERSION:
                raise StateError(
                    f"{p}: session schema version {version} is newer than this augmap supports "
                    f"({SCHEMA_VERSION}); open it with a newer augmap"
                )
        except sqlite3.DatabaseError as e:
            conn.close()
            raise InputError(f"{p}: not a usable SQLite database ({e})") from e
        except BaseException:
            conn.close()
            raise
        store = Store(p, conn)
        row = conn.execute("SELECT COALESCE(SUM(LENGTH(data)), 0) FROM hmd_patches").fetchone()
        store.hmd_patch_bytes = int(row[0])
        return store

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    # -- writing --------------------------------------------------------------------------------
    @contextmanager
    def tx(self) -> Iterator[sqlite3.Cursor]:
        """One transaction: committed (durably) on exit, rolled back on an exception."""
        with self._lock:
            cur = self._conn.cursor()
            cur.execute("BEGIN IMMEDIATE")
            try:
                yield cur
            except BaseException:
                cur.execute("ROLLBACK")
                raise
            cur.execute("COMMIT")

    @staticmethod
    def put_meta(cur: sqlite3.Cursor, key: str, value: Any) -> None:
        cur.execute(
            "INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (key, json.dumps(value))
        )

    @staticmethod
    def put_layer(cur: sqlite3.Cursor, name: str, spec: GridSpec, arr: npt.NDArray[Any]) -> None:
        cur.execute(
            "INSERT OR REPLACE INTO layers(name, spec, dtype, shape, data) VALUES (?, ?, ?, ?, ?)",
            (
                name,
                json.dumps(spec.to_dict()),
                arr.dtype.str,
                json.dumps(list(arr.shape)),
                pack(arr),
            ),
        )

    def put_hmd_snapshot(
        self, cur: sqlite3.Cursor, spec: GridSpec, logodds: npt.NDArray[Any]
    ) -> None:
        self.put_layer(cur, "hmd", spec, logodds)
        cur.execute("DELETE FROM hmd_patches")
        self.hmd_patch_bytes = 0

    def add_hmd_patch(
        self, cur: sqlite3.Cursor, window: Window, patch: npt.NDArray[np.float32]
    ) -> None:
        blob = pack(patch.astype(np.float32))
        cur.execute(
            "INSERT INTO hmd_patches(ix0, iy0, ix1, iy1, data) VALUES (?, ?, ?, ?, ?)",
            (window.ix0, window.iy0, window.ix1, window.iy1, blob),
        )
        self.hmd_patch_bytes += len(blob)

    @staticmethod
    def put_edit(cur: sqlite3.Cursor, rec: EditRecord) -> None:
        cur.execute(
            "INSERT OR REPLACE INTO edits(id, author, time, body, active, redoable, undo_seq) "
            "VALUES (?, ?, ?, ?, ?, ?, ?)",
            (
                rec.id,
                rec.author,
                rec.time,
                json.dumps(rec.edit.to_json()),
                int(rec.active),
                int(rec.redoable),
                rec.undo_seq,
            ),
        )

    @staticmethod
    def put_objects(cur: sqlite3.Cursor, objects: list[dict[str, Any]]) -> None:
        cur.execute("DELETE FROM objects")
        cur.executemany(
            "INSERT INTO objects(pos, id, class_name, polygon, action) VALUES (?, ?, ?, ?, ?)",
            [
                (i, o["id"], o["class_name"], json.dumps(o["polygon"]), o["action"])
                for i, o in enumerate(objects)
            ],
        )

    # -- reading --------------------------------------------------------------------------------
    def meta(self, key: str, default: Any = None) -> Any:
        with self._lock:
            row = self._conn.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return default if row is None else json.loads(row[0])

    def layer(self, name: str) -> tuple[GridSpec, npt.NDArray[Any]] | None:
        with self._lock:
            row = self._conn.execute(
                "SELECT spec, dtype, shape, data FROM layers WHERE name=?", (name,)
            ).fetchone()
        if row is None:
            return None
        spec = GridSpec.from_dict(json.loads(row[0]))
        return spec, unpack(row[3], row[1], tuple(json.loads(row[2])))

    def hmd_patches(self) -> list[tuple[Window, npt.NDArray[np.float32]]]:
        with self._lock:
            rows = self._conn.execute(
                "SELECT ix0, iy0, ix1, iy1, data FROM hmd_patches ORDER BY seq"
            ).fetchall()
        out = []
        for ix0, iy0, ix1, iy1, blob in rows:
            w = Window(ix0, iy0, ix1, iy1)
            out.append((w, unpack(blob, "<f4", (w.height, w.width)).astype(np.float32)))
        return out

    def edits(self) -> list[EditRecord]:
        with self._lock:
            rows = self._conn.execute(
                "SELECT id, author, time, body, active, redoable, undo_seq FROM edits ORDER BY id"
            ).fetchall()
        out = []
        for id_, author, t, body, active, redoable, undo_seq in rows:
            edit = parse_edit(json.loads(body), id_, str(self.path)).edit
            out.append(
                EditRecord(
                    int(id_), author, float(t), edit, bool(active), bool(redoable), int(undo_seq)
                )
            )
        return out

    def objects(self) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._conn.execute(
                "SELECT id, class_name, polygon, action FROM objects ORDER BY pos"
            ).fetchall()
        return [
            {"id": r[0], "class_name": r[1], "polygon": json.loads(r[2]), "action": r[3]}
            for r in rows
        ]
