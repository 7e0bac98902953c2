"""Reading a session database completely, checking every part, naming what is damaged.

:func:`read_contents` reads a database through a read-only connection and returns
:class:`Contents`: everything that could be read and checked, plus one sentence per damaged
part in ``problems`` (the table, the row and what is wrong with it). Nothing is written. A
session opens only when ``problems`` is empty; ``augmap session check`` prints them and
``augmap session repair`` writes what was kept into a new database.

Checks, per table:

- the file: SQLite's ``quick_check`` (torn or zeroed pages);
- ``meta``: ``schema_version`` (an integer, not newer than this augmap), ``spec`` (a grid within
  the session's bounds), ``settings`` (readable and within bounds), ``version`` (an integer);
- ``layers``: ``robot`` (int8, values -1..100) and ``hmd`` (float32, finite) on the session's
  grid: the stored grid, dtype and shape match, the blob inflates to exactly the bytes expected
  (never more: the inflation is bounded);
- ``hmd_patches``: each window inside the grid, each blob exactly its window's bytes;
- ``edits``: each row's id, author, time, flags and body (bounded JSON, a valid edit);
- ``objects``: each row's id, class and polygon (bounded JSON, a valid footprint).
"""

from __future__ import annotations

import math
import sqlite3
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.edits.log import EditRecord
from augmap.edits.ops import parse_edit
from augmap.errors import InputError, StateError
from augmap.grid.spec import GridSpec, Window
from augmap.jsonio import loads_bounded, short_repr
from augmap.merge.objects import ObjectFootprint
from augmap.session.settings import SessionSettings, check_spec

SCHEMA_VERSION = 1
TABLES: dict[str, tuple[str, ...]] = {
    "meta": ("key", "value"),
    "edits": ("id", "author", "time", "body", "active", "redoable", "undo_seq"),
    "layers": ("name", "spec", "dtype", "shape", "data"),
    "hmd_patches": ("seq", "ix0", "iy0", "ix1", "iy1", "data"),
    "objects": ("pos", "id", "class_name", "polygon", "action"),
}
LAYER_DTYPES: dict[str, np.dtype[Any]] = {"robot": np.dtype(np.int8), "hmd": np.dtype("<f4")}
#: Rows tried one by one when a table cannot be read whole (torn pages).
ROW_SCAN_LIMIT = 100_000


class DamagedDatabase(InputError):  # noqa: N818 - a state, not an error kind
    """A session database with damaged parts; ``problems`` names each one."""

    def __init__(self, path: Path, problems: list[str]) -> None:
        self.path = path
        self.problems = list(problems)
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        super().__init__(
            f"{path}: damaged session database: {problems[0]}{more}; see `augmap session check "
            f"{path}`, and `augmap session repair {path} --out NEW.sqlite` keeps every readable "
            "edit and layer"
        )


@dataclass
class Contents:
    """What a session database holds, as far as it could be read."""

    spec: GridSpec | None = None
    settings: SessionSettings | None = None
    version: int = 0
    created: float | None = None
    robot: npt.NDArray[np.int8] | None = None
    hmd: npt.NDArray[np.float32] | None = None
    patches: list[tuple[Window, npt.NDArray[np.float32]]] = field(default_factory=list)
    edits: list[EditRecord] = field(default_factory=list)
    objects: list[ObjectFootprint] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: damaged parts a repair keeps in part (``salvage``)
    salvaged: list[str] = field(default_factory=list)
    #: the parts read, by table (for reports)
    counts: dict[str, int] = field(default_factory=dict)

    def damage(self, text: str) -> None:
        """Record a problem found in the database."""
        self.problems.append(text)


def connect_readonly(path: Path) -> sqlite3.Connection:
    """A read-only connection: reading a database never changes it, nor leaves files beside it.

    Without a ``-wal`` file everything is in the main file, read as immutable (no ``-shm`` is
    made); with one (a session that did not close, e.g. after a kill -9) SQLite reads the log
    through the existing ``-shm``.
    """
    name = str(path.resolve()).replace("?", "%3f").replace("#", "%23")
    wal = Path(str(path) + "-wal")
    mode = "mode=ro" if wal.exists() and wal.stat().st_size > 0 else "immutable=1"
    conn = sqlite3.connect(f"file:{name}?{mode}", uri=True, check_same_thread=False, timeout=30.0)
    conn.text_factory = lenient_text
    return conn


def lenient_text(data: bytes) -> str:
    """SQLite TEXT as str; bytes that are not UTF-8 (a damaged page) become U+FFFD, so the damage
    is reported by the check of the value (a name, JSON) instead of escaping as a decode error."""
    return data.decode("utf-8", errors="replace")


def _tables(conn: sqlite3.Connection) -> dict[str, set[str]]:
    names = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")]
    out: dict[str, set[str]] = {}
    for n in names:
        if n in TABLES:
            out[n] = {str(r[1]) for r in conn.execute(f"PRAGMA table_info({n})")}
    return out


def _json(text: Any, where: str) -> Any:
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    if not isinstance(text, str):
        raise InputError(f"{where}: expected JSON text, got {type(text).__name__}")
    return loads_bounded(text, where, max_bytes=16 * 1024 * 1024)


def _int(v: Any, where: str, lo: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or (lo is not None and v < lo):
        bound = "" if lo is None else f" >= {lo}"
        raise InputError(f"{where}: expected an integer{bound}, got {short_repr(v)}")
    return v


def inflate(blob: Any, nbytes: int, where: str) -> bytes:
    """zlib data that inflates to exactly ``nbytes`` (never inflating more than that)."""
    if not isinstance(blob, bytes):
        raise InputError(f"{where}: expected a compressed blob, got {type(blob).__name__}")
    d = zlib.decompressobj()
    try:
        raw = d.decompress(blob, nbytes + 1)
    except zlib.error as e:
        raise InputError(f"{where}: the blob is not zlib data ({e})") from None
    if len(raw) != nbytes:
        got = f"{len(raw)}" if len(raw) <= nbytes else f"more than {nbytes}"
        raise InputError(f"{where}: the blob holds {got} bytes, expected {nbytes}")
    return raw


def read_spec_json(value: Any, where: str) -> GridSpec:
    """A grid spec from its stored JSON (text or object); InputError names ``where``."""
    d = _json(value, where) if not isinstance(value, dict) else value
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a grid spec object, got {short_repr(d)}")
    try:
        spec = GridSpec.from_dict(d)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{where}: not a grid spec ({short_repr(e, 120)})") from None
    return check_spec(spec, where)


def _rows(
    conn: sqlite3.Connection, c: Contents, table: str, cols: str, order: str
) -> Iterator[tuple[Any, ...]]:
    """The rows of a table; when the table cannot be read whole, row by row by rowid."""
    try:
        rows = conn.execute(f"SELECT {cols} FROM {table} ORDER BY {order}").fetchall()
    except sqlite3.DatabaseError as e:
        c.damage(f"table '{table}' cannot be read whole ({e}); reading row by row")
    else:
        yield from rows
        return
    misses = bad = yielded = 0
    for rowid in range(1, ROW_SCAN_LIMIT + 1):
        try:
            row = conn.execute(f"SELECT {cols} FROM {table} WHERE rowid = ?", (rowid,)).fetchone()
        except sqlite3.DatabaseError:
            bad += 1
            row = None
        if row is None:
            misses += 1
            if misses > 1000:
                break
            continue
        misses = 0
        yielded += 1
        yield row
    if bad and not yielded:
        c.damage(f"table '{table}': no row could be read (its pages are damaged)")
    elif bad:
        c.damage(f"table '{table}': some rows are unreadable ({yielded} read)")


def _meta(conn: sqlite3.Connection, c: Contents, path: Path) -> dict[str, Any]:
    try:
        rows = conn.execute("SELECT key, value FROM meta").fetchall()
    except sqlite3.DatabaseError as e:
        c.damage(f"table 'meta' cannot be read ({e})")
        return {}
    meta = {str(k): v for k, v in rows}
    if "schema_version" not in meta:
        raise InputError(f"{path}: not an augmap session database (no schema_version)")
    try:
        version = _int(
            _json(meta["schema_version"], "meta 'schema_version'"), "meta 'schema_version'", 1
        )
    except InputError as e:
        c.damage(str(e))
    else:
        if version > SCHEMA_VERSION:
            raise StateError(
                f"{path}: session schema version {version} is newer than this augmap supports "
                f"({SCHEMA_VERSION}); open it with a newer augmap"
            )
    return meta


def read_contents(
    conn: sqlite3.Connection,
    path: Path,
    fallback_spec: GridSpec | None = None,
    salvage: bool = False,
) -> Contents:
    """Everything in a session database that can be read and checked (see the module doc).

    ``fallback_spec`` is the grid to check the layers and edits against when the stored one is
    lost (a repair finds it in a layer row); its absence is still reported as damage. With
    ``salvage`` (a repair), an edit whose body is valid but whose author, time or flags are
    damaged is kept (author "unknown", the time 0, inactive), and the damage still reported.

    Raises:
        InputError: not an SQLite database, or not an augmap session at all.
        StateError: a session of a newer schema.
    """
    c = Contents()
    try:
        tables = _tables(conn)
    except sqlite3.DatabaseError as e:
        raise InputError(f"{path}: not a usable SQLite database ({e})") from None
    except UnicodeDecodeError:  # SQLite's own message quotes the damaged schema's bytes
        raise InputError(
            f"{path}: not a usable SQLite database (its schema holds bytes that are not UTF-8: "
            "a damaged page)"
        ) from None
    if "meta" not in tables:
        raise InputError(f"{path}: not an augmap session database (no 'meta' table)")
    try:
        check = [str(r[0]) for r in conn.execute("PRAGMA quick_check(20)").fetchall()]
    except sqlite3.DatabaseError as e:
        check = [str(e)]
    if check != ["ok"]:
        c.damage(f"the file is damaged: {'; '.join(check)[:300]}")
    for name, cols in TABLES.items():
        if name not in tables:
            c.damage(f"table '{name}' is missing")
        elif set(cols) - tables[name]:
            c.damage(
                f"table '{name}' lacks column(s) {', '.join(sorted(set(cols) - tables[name]))}"
            )
            del tables[name]
    meta = _meta(conn, c, path)
    _read_meta(c, meta)
    if c.spec is None:
        c.spec = fallback_spec
    if c.spec is None:
        return c  # nothing on a grid can be checked without the grid
    if "layers" in tables:
        _read_layers(conn, c)
    if "hmd_patches" in tables:
        _read_patches(conn, c)
    if "edits" in tables:
        _read_edits(conn, c, salvage)
    if "objects" in tables:
        _read_objects(conn, c)
    return c


def _read_meta(c: Contents, meta: dict[str, Any]) -> None:
    if "spec" not in meta:
        c.damage("meta 'spec' (the grid) is missing")
    else:
        try:
            c.spec = read_spec_json(meta["spec"], "meta 'spec'")
        except InputError as e:
            c.damage(str(e))
    try:
        c.settings = SessionSettings.from_json(_json(meta.get("settings", "{}"), "meta 'settings'"))
    except InputError as e:
        c.damage(f"meta 'settings': {e}")
    try:
        c.version = _int(_json(meta.get("version", "0"), "meta 'version'"), "meta 'version'", 0)
    except InputError as e:
        c.damage(str(e))
    created = meta.get("created")
    if created is not None:
        try:
            t = _json(created, "meta 'created'")
            c.created = float(t) if isinstance(t, int | float) and math.isfinite(t) else None
        except InputError:
            c.created = None


def _read_layers(conn: sqlite3.Connection, c: Contents) -> None:
    assert c.spec is not None
    n = 0
    for name, spec_json, dtype, shape_json, blob in _rows(
        conn, c, "layers", "name, spec, dtype, shape, data", "name"
    ):
        where = f"layer '{name}'"
        if name not in LAYER_DTYPES:
            c.damage(f"{where}: not a layer augmap stores")
            continue
        try:
            spec = read_spec_json(spec_json, f"{where}: spec")
            if spec != c.spec:
                raise InputError(f"{where}: stored on another grid than the session's")
            want = LAYER_DTYPES[name]
            if not isinstance(dtype, str) or np.dtype(dtype) != want:
                raise InputError(f"{where}: dtype {short_repr(dtype)}, expected {want.str}")
            shape = _json(shape_json, f"{where}: shape")
            if shape != list(c.spec.shape):
                raise InputError(
                    f"{where}: shape {short_repr(shape)}, expected {list(c.spec.shape)}"
                )
            raw = inflate(blob, c.spec.width * c.spec.height * want.itemsize, where)
            arr = np.frombuffer(raw, dtype=want).reshape(c.spec.shape).copy()
        except (InputError, TypeError, ValueError) as e:
            c.damage(str(e) if isinstance(e, InputError) else f"{where}: {e}")
            continue
        if name == "robot":
            if arr.size and (int(arr.min()) < -1 or int(arr.max()) > 100):
                c.damage(f"{where}: values outside -1..100 ({int(arr.min())}..{int(arr.max())})")
                continue
            c.robot = arr.astype(np.int8)
        else:
            if not np.isfinite(arr).all():
                c.damage(f"{where}: holds non-finite log-odds")
                continue
            c.hmd = arr.astype(np.float32)
        n += 1
    c.counts["layers"] = n


def _read_patches(conn: sqlite3.Connection, c: Contents) -> None:
    assert c.spec is not None
    for seq, ix0, iy0, ix1, iy1, blob in _rows(
        conn, c, "hmd_patches", "seq, ix0, iy0, ix1, iy1, data", "seq"
    ):
        where = f"hmd patch {seq}"
        try:
            w = Window(*(_int(v, f"{where}: window", 0) for v in (ix0, iy0, ix1, iy1)))
            if w.empty or w.ix1 > c.spec.width or w.iy1 > c.spec.height:
                raise InputError(
                    f"{where}: window {w.as_list()} is not inside the {c.spec.width} x "
                    f"{c.spec.height} grid"
                )
            raw = inflate(blob, w.width * w.height * 4, where)
            patch = np.frombuffer(raw, dtype="<f4").reshape(w.height, w.width).astype(np.float32)
            if not np.isfinite(patch).all():
                raise InputError(f"{where}: holds non-finite log-odds")
        except InputError as e:
            c.damage(str(e))
            continue
        c.patches.append((w, patch))
    c.counts["hmd_patches"] = len(c.patches)


def _read_edits(conn: sqlite3.Connection, c: Contents, salvage: bool) -> None:
    for id_, author, t, body, active, redoable, undo_seq in _rows(
        conn, c, "edits", "id, author, time, body, active, redoable, undo_seq", "id"
    ):
        where = f"edit {short_repr(id_)}"
        try:
            eid = _int(id_, f"{where}: id", 1)
            edit = parse_edit(_json(body, f"{where}: body"), eid, None).edit
        except InputError as e:
            msg = str(e).replace(f"edits[{id_}]: ", "")
            c.damage(msg if msg.startswith(where) else f"{where}: {msg}")
            continue
        try:
            if not isinstance(author, str) or not author.strip():
                raise InputError(f"{where}: author {short_repr(author)} is not a name")
            if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
                raise InputError(f"{where}: time {short_repr(t)} is not a number")
            flags = [_int(v, f"{where}: flag", 0) for v in (active, redoable)]
            if any(v > 1 for v in flags):
                raise InputError(f"{where}: active/redoable flags must be 0 or 1, got {flags}")
            seq = _int(undo_seq, f"{where}: undo_seq", 0)
        except InputError as e:
            if not salvage:
                c.damage(str(e))
                continue
            c.salvaged.append(f"{e}: kept, as an undone edit by 'unknown'")
            ok_author = isinstance(author, str) and author.strip()
            ok_t = isinstance(t, int | float) and not isinstance(t, bool) and math.isfinite(t)
            rec = EditRecord(
                eid, author if ok_author else "unknown", float(t) if ok_t else 0.0, edit, False
            )
            c.edits.append(rec)
            continue
        c.edits.append(EditRecord(eid, author, float(t), edit, bool(flags[0]), bool(flags[1]), seq))
    c.counts["edits"] = len(c.edits)


def _read_objects(conn: sqlite3.Connection, c: Contents) -> None:
    for pos, oid, cls, poly, action in _rows(
        conn, c, "objects", "pos, id, class_name, polygon, action", "pos"
    ):
        where = f"object {short_repr(oid)} (row {pos})"
        try:
            if not isinstance(oid, str) or not isinstance(cls, str) or not isinstance(action, str):
                raise InputError(f"{where}: id, class and action must be text")
            polygon = _json(poly, f"{where}: polygon")
            c.objects.append(
                ObjectFootprint.from_json(
                    {"id": oid, "class_name": cls, "polygon": polygon, "action": action}
                )
            )
        except InputError as e:
            c.damage(str(e))
    c.counts["objects"] = len(c.objects)


def spec_from_layers(conn: sqlite3.Connection) -> GridSpec | None:
    """The grid a layer row was stored on (to repair a database whose meta spec is lost)."""
    try:
        rows = conn.execute("SELECT spec FROM layers ORDER BY name DESC").fetchall()
    except sqlite3.DatabaseError:
        return None
    for (text,) in rows:
        try:
            return read_spec_json(text, "layer spec")
        except InputError:
            continue
    return None
