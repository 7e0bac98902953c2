"""``augmap session check`` and ``augmap session repair``: damaged session databases.

:func:`check_database` reads a database read-only and lists every damaged part. A repair
(:func:`repair_database`) writes a new database holding everything that could be read and
checked: the grid (from ``meta``, or else from a layer row), the settings (defaults when they
are damaged), the robot layer, the HMD layer with its readable patches folded in, every readable
edit (with its author, time and undo state; an edit whose author, time or flags are damaged is
kept as an undone edit by "unknown") and object; it reports what it kept and what it dropped,
then opens the new database once to prove it whole. The damaged file is not changed.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from augmap.errors import InputError
from augmap.session.contents import Contents, connect_readonly, read_contents, spec_from_layers
from augmap.session.settings import SessionSettings
from augmap.session.store import Store


@dataclass
class RepairReport:
    """What a repair kept and dropped (one sentence each)."""

    out: Path
    kept: list[str] = field(default_factory=list)
    fixed: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)


def check_database(path: str | Path, salvage: bool = False) -> Contents:
    """Read and check a session database (read-only); ``problems`` lists the damage.

    ``salvage``: keep edits with a valid body but a damaged author, time or flags (a repair).

    Raises:
        InputError: no such file, or not an augmap session database at all.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such session database")
    try:
        conn = connect_readonly(p)
    except sqlite3.Error as e:
        raise InputError(f"{p}: cannot open the session database ({e})") from None
    try:
        c = read_contents(conn, p, salvage=salvage)
        if c.spec is None:
            fallback = spec_from_layers(conn)
            if fallback is not None:
                c = read_contents(conn, p, fallback, salvage)
    finally:
        conn.close()
    return c


def repair_database(path: str | Path, out: str | Path) -> RepairReport:
    """Write what is readable in ``path`` into a new database ``out`` (see the module doc).

    Raises:
        InputError: ``out`` exists, or nothing can be saved (not a session; the grid is lost).
    """
    src, dst = Path(path), Path(out)
    if dst.exists():
        raise InputError(f"{dst}: already exists; give a new file for --out")
    if dst.resolve() == src.resolve():
        raise InputError("--out must be a new file, not the damaged database")
    c = check_database(src, salvage=True)
    if c.spec is None:
        raise InputError(
            f"{src}: cannot repair: the grid (meta 'spec') is lost and no layer records it"
        )
    report = RepairReport(dst, fixed=list(c.salvaged), dropped=list(c.problems))
    settings = c.settings
    if settings is None:
        settings = SessionSettings()
        report.kept.append("default settings (the stored ones were damaged)")
    else:
        report.kept.append("the settings")
    spec = c.spec
    store = Store.create(dst, spec, settings.to_json())
    try:
        hmd = c.hmd if c.hmd is not None else np.zeros(spec.shape, dtype=np.float32)
        for win, patch in c.patches:
            hmd[win.slices] = patch
        with store.tx() as cur:
            if c.robot is not None:
                Store.put_layer(cur, "robot", spec, c.robot)
                report.kept.append("the robot layer")
            if c.hmd is not None or c.patches:
                store.put_hmd_snapshot(cur, spec, hmd)
                n = len(c.patches)
                report.kept.append(
                    "the HMD layer" + (f" with {n} patch(es) folded in" if n else "")
                )
            for rec in c.edits:
                Store.put_edit(cur, rec)
            Store.put_objects(cur, [o.to_json() for o in c.objects])
            Store.put_meta(cur, "version", c.version)
            if c.created is not None:
                Store.put_meta(cur, "created", c.created)
    finally:
        store.close()
    active = sum(1 for r in c.edits if r.active)
    report.kept.append(f"{len(c.edits)} edit(s) ({active} active)")
    report.kept.append(f"{len(c.objects)} object(s)")
    report.kept.append(f"the {spec.width} x {spec.height} grid at {spec.resolution:g} m/cell")
    from augmap.session.core import Session

    Session.open(dst).close()  # the repaired database opens
    return report
