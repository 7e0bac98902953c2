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

Opening reads and checks everything first through a read-only connection
(:mod:`augmap.session.contents`): a damaged database is refused naming what is damaged, and a
failed open never changes the file. A ``-wal`` or ``-shm`` file that cannot be written (an
immutable flag, a foreign owner) is refused before SQLite maps it. A database that cannot be
written at all (a read-only file or file system) opens read-only: reads work, updates raise
:class:`StorageError`.

Writes that cannot reach the disk (full, read-only, I/O error, locked by another process) raise
:class:`StorageError` (``kind``: "full", "read-only", "io", "busy"), roll back, and leave the
database as it was; one warning is logged per episode (not per write), and the first write that
succeeds again ends it (logged too). :meth:`Store.status` reports the current state.
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import threading
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.edits.log import EditRecord
from augmap.errors import AugmapError, InputError, StateError
from augmap.grid.spec import GridSpec, Window
from augmap.session.contents import (
    SCHEMA_VERSION,
    Contents,
    DamagedDatabase,
    connect_readonly,
    lenient_text,
    read_contents,
)

log = logging.getLogger("augmap.session")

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

#: HTTP status the server answers for each kind of storage failure
STORAGE_STATUS = {"full": 507, "io": 507, "read-only": 503, "busy": 503}


class StorageError(AugmapError):
    """An update that could not be written (nothing was changed).

    Attributes:
        kind: "full" (no space), "read-only", "io" (a disk error), "busy" (locked elsewhere).
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind

    @property
    def status(self) -> int:
        """The HTTP status a server answers with: 507 for a full disk or disk error, else 503."""
        return STORAGE_STATUS.get(self.kind, 503)


def _kind(e: sqlite3.Error) -> str:
    code = getattr(e, "sqlite_errorcode", None)
    base = code & 0xFF if isinstance(code, int) else None
    text = str(e).lower()
    if base == sqlite3.SQLITE_FULL or "disk is full" in text:
        return "full"
    if base in (sqlite3.SQLITE_READONLY, sqlite3.SQLITE_PERM, sqlite3.SQLITE_CANTOPEN) or (
        "readonly" in text or "read-only" in text
    ):
        return "read-only"
    if base in (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED) or "locked" in text:
        return "busy"
    return "io"


_REASONS = {
    "full": "the disk holding the session database is full",
    "read-only": "the session database cannot be written (read-only file or file system)",
    "io": "the session database could not be written (disk error)",
    "busy": "the session database is locked by another process",
}


def pack(arr: npt.NDArray[Any]) -> bytes:
    """An array's bytes, zlib-compressed (fast level), for a BLOB column."""
    return zlib.compress(np.ascontiguousarray(arr).tobytes(), 1)


def _check_sidecars(p: Path) -> None:
    """Refuse -wal/-shm files SQLite could not write: mapping them read-only ends in SIGBUS."""
    for suffix in ("-wal", "-shm"):
        side = Path(str(p) + suffix)
        if side.exists() and not os.access(side, os.R_OK | os.W_OK):
            raise InputError(
                f"{side}: this file of the session database cannot be written (permissions "
                "or an immutable flag); fix it, or move the database and its -wal/-shm files"
            )


class Store:
    """A session database. Use :meth:`create` or :meth:`open`; writes go through :meth:`tx`.

    Attributes:
        contents: what :meth:`open` read and checked (the session takes it, then drops it).
        read_only: why the database opened read-only (None: writable).
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, synchronous: str = "FULL") -> None:
        self.path = path
        self._conn = conn
        self._lock = threading.RLock()
        self._synchronous = synchronous
        self.hmd_patch_bytes = 0
        self.contents: Contents | None = None
        self.read_only: str | None = None
        self.failure: tuple[str, str, float] | None = None  # kind, reason, since
        self.failures = 0
        self._reconnect = False

    # -- opening --------------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path, synchronous: str) -> sqlite3.Connection:
        if synchronous.upper() not in ("FULL", "NORMAL", "EXTRA"):
            raise InputError(f"synchronous must be FULL, NORMAL or EXTRA, got {synchronous!r}")
        conn = sqlite3.connect(
            str(path), isolation_level=None, check_same_thread=False, timeout=30.0
        )
        conn.text_factory = lenient_text
        try:
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute(f"PRAGMA synchronous={synchronous.upper()}")
            conn.execute("PRAGMA foreign_keys=ON")
        except BaseException:
            conn.close()
            raise
        return conn

    @staticmethod
    def create(
        path: str | Path, spec: GridSpec, settings: dict[str, Any], synchronous: str = "FULL"
    ) -> Store:
        """A new database at ``path`` (refuses one that already holds a session)."""
        p = Path(path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"{p.parent}: cannot create the folder ({e.strerror})") from None
        _check_sidecars(p)
        try:
            conn = Store._connect(p, synchronous)
        except sqlite3.Error as e:
            raise InputError(f"{p}: cannot create a session database here ({e})") from None
        try:
            has = conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table' AND name='meta'"
            ).fetchone()
            if has and conn.execute("SELECT 1 FROM meta WHERE key='schema_version'").fetchone():
                raise StateError(
                    f"{p} already holds a session: open it with Session.open({str(p)!r})"
                )
            store = Store(p, conn, synchronous)
            with store.tx() as cur:
                for stmt in _SCHEMA.strip().split(";"):
                    if stmt.strip():
                        cur.execute(stmt)
                store.put_meta(cur, "schema_version", SCHEMA_VERSION)
                store.put_meta(cur, "spec", spec.to_dict())
                store.put_meta(cur, "settings", settings)
                store.put_meta(cur, "version", 0)
                store.put_meta(cur, "created", time.time())
        except sqlite3.DatabaseError as e:
            conn.close()
            raise InputError(f"{p}: not a usable SQLite database ({e})") from None
        except BaseException:
            conn.close()
            raise
        return store

    @staticmethod
    def open(path: str | Path, synchronous: str = "FULL") -> Store:
        """An existing database, read and checked completely first (``contents``).

        Raises:
            InputError: a missing file, not a session, a -wal/-shm file that cannot be written.
            DamagedDatabase: damaged parts (each named); the file is left as it was.
            StateError: a session of a newer schema.
        """
        p = Path(path)
        if not p.is_file():
            raise InputError(f"{p}: no such session database")
        _check_sidecars(p)
        try:
            ro = connect_readonly(p)
        except sqlite3.Error as e:
            raise InputError(f"{p}: cannot open the session database ({e})") from None
        try:
            contents = read_contents(ro, p)
        finally:
            ro.close()
        if contents.problems:
            raise DamagedDatabase(p, contents.problems)
        read_only: str | None = None
        try:
            conn = Store._connect(p, synchronous)
            conn.execute("BEGIN IMMEDIATE")  # can it be written at all?
            conn.execute("ROLLBACK")
        except sqlite3.Error as e:
            if _kind(e) not in ("read-only", "busy"):
                raise InputError(f"{p}: cannot open the session database ({e})") from None
            read_only = f"{_REASONS[_kind(e)]} ({e})"
            conn = connect_readonly(p)
            log.warning("%s: opened read-only: %s", p, read_only)
        store = Store(p, conn, synchronous)
        store.contents = contents
        store.read_only = read_only
        if read_only is not None:
            store.failure = (
                "read-only" if "read-only" in read_only else "busy",
                read_only,
                time.time(),
            )
        row = conn.execute("SELECT COALESCE(SUM(LENGTH(data)), 0) FROM hmd_patches").fetchone()
        store.hmd_patch_bytes = int(row[0])
        return store

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._conn.close()

    # -- writing --------------------------------------------------------------------------------
    def _failed(self, e: sqlite3.Error) -> StorageError:
        kind = _kind(e)
        reason = f"{_REASONS[kind]} ({e})"
        self.failures += 1
        if self.failure is None or self.failure[0] != kind:
            log.warning("%s: writes refused: %s", self.path, reason)
            self.failure = (kind, reason, time.time())
        if kind == "io":
            self._reconnect = True  # after an I/O error the connection may be unusable
        return StorageError(kind, f"not saved: {reason}; nothing was changed")

    def _succeeded(self) -> None:
        if self.failure is not None and self.read_only is None:
            log.warning(
                "%s: writes resumed after %.0f s (%d refused)",
                self.path,
                time.time() - self.failure[2],
                self.failures,
            )
            self.failure = None
            self.failures = 0

    def _ensure_connection(self) -> None:
        if not self._reconnect:
            return
        with suppress(sqlite3.Error):
            self._conn.close()
        try:
            self._conn = Store._connect(self.path, self._synchronous)
        except sqlite3.Error as e:
            raise self._failed(e) from None
        self._reconnect = False

    @contextmanager
    def tx(self) -> Iterator[sqlite3.Cursor]:
        """One transaction: committed (durably) on exit, rolled back on an exception.

        Raises:
            StorageError: the database could not be written; nothing was changed.
        """
        with self._lock:
            if self.read_only is not None:
                self.failures += 1
                raise StorageError(
                    "read-only" if "read-only" in self.read_only else "busy",
                    f"not saved: {self.read_only}; nothing was changed",
                )
            self._ensure_connection()
            try:
                cur = self._conn.cursor()
                cur.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as e:
                raise self._failed(e) from None
            try:
                yield cur
            except sqlite3.Error as e:
                with suppress(sqlite3.Error):
                    cur.execute("ROLLBACK")
                raise self._failed(e) from None
            except BaseException:
                with suppress(sqlite3.Error):
                    cur.execute("ROLLBACK")
                raise
            try:
                cur.execute("COMMIT")
            except sqlite3.Error as e:
                with suppress(sqlite3.Error):
                    cur.execute("ROLLBACK")
                raise self._failed(e) from None
            self._succeeded()

    def status(self) -> dict[str, Any]:
        """``{"state": "ok" | kind, "reason", "since", "refused", "free_bytes"}``."""
        free: int | None = None
        with suppress(OSError):
            st = os.statvfs(self.path.parent)
            free = st.f_bavail * st.f_frsize
        if self.failure is None:
            return {"state": "ok", "free_bytes": free}
        kind, reason, since = self.failure
        return {
            "state": kind,
            "reason": reason,
            "since": since,
            "refused": self.failures,
            "free_bytes": free,
        }

    @staticmethod
    def put_meta(cur: sqlite3.Cursor, key: str, value: Any) -> None:
        """Store a JSON value under ``key`` in the meta table (inside the caller's transaction)."""
        cur.execute(
            "INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (key, json.dumps(value))
        )

    @staticmethod
    def put_layer(cur: sqlite3.Cursor, name: str, spec: GridSpec, arr: npt.NDArray[Any]) -> None:
        """Store a whole layer with its spec, dtype and shape (inside the caller's transaction)."""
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
        """Store the HMD log-odds as a new snapshot and drop the patches it supersedes."""
        self.put_layer(cur, "hmd", spec, logodds)
        cur.execute("DELETE FROM hmd_patches")
        self.hmd_patch_bytes = 0

    def add_hmd_patch(
        self, cur: sqlite3.Cursor, window: Window, patch: npt.NDArray[np.float32]
    ) -> None:
        """Append a window of changed HMD log-odds (folded into a snapshot later)."""
        blob = pack(patch.astype(np.float32))
        cur.execute(
            "INSERT INTO hmd_patches(ix0, iy0, ix1, iy1, data) VALUES (?, ?, ?, ?, ?)",
            (window.ix0, window.iy0, window.ix1, window.iy1, blob),
        )
        self.hmd_patch_bytes += len(blob)

    @staticmethod
    def put_edit(cur: sqlite3.Cursor, rec: EditRecord) -> None:
        """Insert or update an edit record (inside the caller's transaction)."""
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
        """Replace the stored object list (inside the caller's transaction)."""
        cur.execute("DELETE FROM objects")
        cur.executemany(
            "INSERT INTO objects(pos, id, class_name, polygon, action) VALUES (?, ?, ?, ?, ?)",
            [
                (i, o["id"], o["class_name"], json.dumps(o["polygon"]), o["action"])
                for i, o in enumerate(objects)
            ],
        )
