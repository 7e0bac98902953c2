"""Session databases that are damaged, on a full disk or read-only: clear errors, nothing lost."""

from __future__ import annotations

import hashlib
import logging
import shutil
import sqlite3
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from augmap.edits.ops import Action, RectangleEdit
from augmap.errors import InputError, StateError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams
from augmap.session import Session
from augmap.session.contents import DamagedDatabase
from augmap.session.repair import check_database, repair_database
from augmap.session.store import StorageError

from .smalldisk import fill, remount, small_disk

REPRO = Path("/work/shared/repro/corrupt-db")
SPEC = GridSpec(0.05, 60, 40, (-1.0, -1.0, 0.0))
#: what the error must name for each recorded damaged database
NEEDLES = {
    "edit-author-null": "edit 1: author None is not a name",
    "edit-body-huge-coord": "edit 1: field 'points.1.0'",
    "edit-body-not-json": "edit 1: body: not valid JSON",
    "hmd-patch-bad": "hmd patch 1: the blob is not zlib data",
    "hmd-patch-outside": "hmd patch 1: window [10000, 10000, 10005, 10005] is not inside",
    "layer-blob-garbage": "layer 'robot': the blob is not zlib data",
    "layer-dtype-wrong": "layer 'robot': dtype '<c16'",
    "layer-shape-wrong": "layer 'robot': shape [7, 7], expected [100, 120]",
    "no-edits-table": "table 'edits' is missing",
    "no-hmd-patches-table": "table 'hmd_patches' is missing",
    "no-layers-table": "table 'layers' is missing",
    "object-polygon-notjson": "object 'o1' (row 0): polygon: not valid JSON",
    "schema-string": "meta 'schema_version': expected an integer",
    "settings-garbage": "meta 'settings'",
    "spec-huge": "meta 'spec': a grid of 1000000 x 1000000 cells",
    "spec-missing": "meta 'spec' (the grid) is missing",
    "spec-not-json": "meta 'spec': not valid JSON",
    "version-string": "meta 'version': expected an integer",
    "zeroed-middle": "the file is damaged",
}


def digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def sidecars(p: Path) -> list[Path]:
    return [q for q in (Path(f"{p}-wal"), Path(f"{p}-shm")) if q.exists()]


def good_session(path: Path) -> Session:
    s = Session(SPEC, db=path, costmap=CostmapParams(robot_radius=0.1, inflation_radius=0.2))
    m = np.zeros(SPEC.shape, dtype=np.int8)
    m[0, :] = 100
    s.set_robot_map(m)
    s.add_hmd_observation((0.0, 0.0), [[1.0, 0.5], [0.5, 1.0]])
    for i in range(5):
        x = -0.8 + 0.3 * i
        s.apply_edits([RectangleEdit(Action.OCCUPY, (x, 0.0), (x + 0.2, 0.2))], author=f"u{i}")
    s.undo()
    s.set_objects([{"id": "t1", "class_name": "table", "polygon": [[0, 0], [0.5, 0], [0.5, 0.5]]}])
    return s


def damaged_copies(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """A real session damaged in each family, made here (independent of the recorded files)."""
    base = tmp_path / "good.sqlite"
    good_session(base).close()
    cases: dict[str, tuple[str, str]] = {
        "layer-not-zlib": ("UPDATE layers SET data = x'00112233' WHERE name='robot'", "the blob"),
        "layer-too-big": (
            "UPDATE layers SET data = ? WHERE name='robot'",
            "holds more than 2400 bytes",
        ),
        "edit-body": ('UPDATE edits SET body = \'{"op": "blob"}\' WHERE id = 2', "edit 2"),
        "edit-time": ("UPDATE edits SET time = 'soon' WHERE id = 3", "edit 3: time 'soon'"),
        "objects-table": ("DROP TABLE objects", "table 'objects' is missing"),
        "spec": ("UPDATE meta SET value = '{\"resolution\": -1}' WHERE key='spec'", "meta 'spec'"),
        "deep-edit": (
            "UPDATE edits SET body = '" + "[" * 5000 + "]" * 5000 + "' WHERE id = 1",
            "edit 1: body: nested deeper",
        ),
    }
    out = {}
    for name, (sql, needle) in cases.items():
        p = tmp_path / f"{name}.sqlite"
        shutil.copy(base, p)
        conn = sqlite3.connect(p)
        if "?" in sql:
            conn.execute(sql, (zlib.compress(b"\0" * 100_000),))
        else:
            conn.execute(sql)
        conn.commit()
        conn.execute("PRAGMA journal_mode=DELETE")  # everything in the main file, no sidecars
        conn.close()
        out[name] = (p, needle)
    return out


def assert_refused_unchanged(p: Path, needle: str) -> None:
    before = digest(p)
    with pytest.raises(DamagedDatabase) as ei:
        Session.open(p)
    msg = str(ei.value)
    assert needle in msg, msg
    assert str(p) in msg and "augmap session repair" in msg and "\n" not in msg
    assert digest(p) == before and not sidecars(p)  # nothing written, nothing left beside it
    c = check_database(p)
    assert any(needle in x for x in c.problems), c.problems
    assert digest(p) == before


@pytest.mark.skipif(not REPRO.is_dir(), reason=f"{REPRO} is not on this machine")
@pytest.mark.parametrize("name", sorted(NEEDLES))
def test_recorded_damaged_databases(tmp_path: Path, name: str) -> None:
    p = tmp_path / f"{name}.sqlite"
    shutil.copy(REPRO / f"{name}.sqlite", p)
    p.chmod(0o644)
    assert_refused_unchanged(p, NEEDLES[name])
    out = tmp_path / "repaired.sqlite"
    report = repair_database(p, out)  # a lost grid is found in the layer rows
    assert report.dropped or report.fixed
    s = Session.open(out)  # the repaired database opens, on the session's grid
    assert s.spec.width == 120 and s.spec.height == 100
    s.close()
    assert check_database(out).problems == []


def test_damaged_databases_made_here(tmp_path: Path) -> None:
    for name, (p, needle) in damaged_copies(tmp_path).items():
        assert_refused_unchanged(p, needle)
        out = tmp_path / f"{name}-repaired.sqlite"
        report = repair_database(p, out)
        s = Session.open(out)
        kept = {r.id for r in s.edit_records()}
        if name.startswith("edit-") or name == "deep-edit":
            assert len(kept) == 4 or (name == "edit-time" and len(kept) == 5), (name, kept)
        else:
            assert kept == {1, 2, 3, 4, 5}, (name, kept)
        if name.startswith("layer-"):
            assert (s.layer("robot") == -1).all()  # the damaged layer was dropped
        elif name != "spec":
            assert (s.layer("robot")[0] == 100).all()
        assert any(needle in d for d in report.dropped + report.fixed), (name, report)
        s.close()


def test_repair_keeps_everything_of_a_good_database(tmp_path: Path) -> None:
    p = tmp_path / "good.sqlite"
    s = good_session(p)
    aug, cost, edits = s.layer("augmented"), s.costmap(), s.edits(include_undone=True)
    s.close()
    before = digest(p)
    report = repair_database(p, tmp_path / "copy.sqlite")
    assert report.dropped == [] and report.fixed == []
    assert digest(p) == before
    r = Session.open(tmp_path / "copy.sqlite")
    np.testing.assert_array_equal(r.layer("augmented"), aug)
    np.testing.assert_array_equal(r.costmap(), cost)
    assert r.edits(include_undone=True) == edits
    r.close()
    with pytest.raises(InputError, match="already exists"):
        repair_database(p, tmp_path / "copy.sqlite")


def run_main(args: list[str], monkeypatch: Any, capsys: Any) -> tuple[int, str, str]:
    from augmap.cli import main

    monkeypatch.setattr(sys, "argv", ["augmap", *args])
    code = 0
    try:
        main()
    except SystemExit as e:
        code = int(e.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_session_check_and_repair_commands(tmp_path: Path, monkeypatch: Any, capsys: Any) -> None:
    cases = damaged_copies(tmp_path)
    good = tmp_path / "good.sqlite"
    code, out, _ = run_main(["session", "check", str(good)], monkeypatch, capsys)
    assert code == 0 and out.startswith(f"{good}: ok") and "5 edits" in out
    bad, needle = cases["edit-body"]
    code, out, _ = run_main(["session", "check", str(bad)], monkeypatch, capsys)
    assert code == 1 and "damaged, 1 problem(s)" in out and needle in out
    new = tmp_path / "fixed.sqlite"
    code, out, _ = run_main(["session", "repair", str(bad), "--out", str(new)], monkeypatch, capsys)
    assert code == 0 and "kept: 4 edit(s)" in out and "dropped: edit 2" in out
    code, out, _ = run_main(["session", "check", str(new)], monkeypatch, capsys)
    assert code == 0
    code, _, err = run_main(["session", "check", str(tmp_path / "none")], monkeypatch, capsys)
    assert code == 2 and err.startswith("error: ") and "no such session database" in err
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all" * 100)
    code, _, err = run_main(
        ["session", "check", str(tmp_path / "junk.sqlite")], monkeypatch, capsys
    )
    assert code == 2 and "not a usable SQLite database" in err


def test_serve_refuses_a_damaged_database_with_one_line(tmp_path: Path) -> None:
    p, _ = damaged_copies(tmp_path)["layer-not-zlib"]
    r = subprocess.run(
        [sys.executable, "-m", "augmap.cli", "serve", "--db", str(p), "--port", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "damaged session database" in lines[0] and "layer 'robot'" in lines[0]


def test_a_good_database_is_not_changed_by_a_failed_open(tmp_path: Path) -> None:
    p = tmp_path / "good.sqlite"
    good_session(p).close()
    conn = sqlite3.connect(p)
    conn.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    conn.commit()
    conn.close()
    before = digest(p)
    with pytest.raises(StateError, match="newer than this augmap"):
        Session.open(p)
    assert digest(p) == before and not sidecars(p)
    # an immutable -shm would be mapped read-only by SQLite and end in SIGBUS: refused first
    q = tmp_path / "good2.sqlite"
    good_session(q).close()
    shm = Path(f"{q}-shm")
    shm.write_bytes(b"")
    r = subprocess.run(["chattr", "+i", str(shm)], capture_output=True, check=False)
    if r.returncode != 0:
        pytest.skip("chattr +i is not available here")
    try:
        before = digest(q)
        with pytest.raises(InputError, match="-shm: this file of the session database cannot"):
            Session.open(q)
        assert digest(q) == before
    finally:
        subprocess.run(["chattr", "-i", str(shm)], check=False)


def test_full_disk_refuses_updates_and_resumes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="augmap.session")
    with small_disk(tmp_path / "disk", 1024) as disk:
        db = disk / "s.sqlite"
        s = good_session(db)
        filler = fill(disk)
        v0, n0, aug0 = s.version, len(s.edits(include_undone=True)), s.layer("augmented")
        refused = 0
        acked: list[int] = []
        for i in range(400):  # small edits may still fit in the log's free pages for a while
            x = -0.9 + 0.002 * i
            try:
                acked += s.apply_edits(
                    [RectangleEdit(Action.FREE, (x, 0.5), (x + 0.1, 0.9))], author="full"
                )
            except StorageError as e:
                assert e.kind == "full" and e.status == 507 and "disk" in str(e)
                refused += 1
                if refused >= 20:
                    break
        assert refused >= 20, "the disk never filled"
        assert len(s.edits(include_undone=True)) == n0 + len(acked)  # refused ones left no trace
        st = s.storage_status()
        assert st["state"] == "full" and st["refused"] >= 20 and "full" in st["reason"]
        with pytest.raises(StorageError):
            s.undo()
        warnings = [r for r in caplog.records if "writes refused" in r.getMessage()]
        assert len(warnings) == 1  # one line for the whole episode
        filler.unlink()
        acked += s.apply_edits([RectangleEdit(Action.OCCUPY, (1, 0.5), (1.2, 0.7))], author="back")
        assert s.storage_status()["state"] == "ok"
        assert any("writes resumed" in r.getMessage() for r in caplog.records)
        assert s.version > v0 and aug0.shape == s.layer("augmented").shape
        s.close()
        r = Session.open(db)
        ids = {e.id for e in r.edit_records()}
        assert set(acked) <= ids and len(ids) == n0 + len(acked)
        r.check_consistency()
        r.close()


def test_read_only_database_serves_reads_and_refuses_updates(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", 2048) as disk:
        db = disk / "s.sqlite"
        s = good_session(db)
        aug = s.layer("augmented")
        s.close()
        remount(disk, "ro")
        try:
            r = Session.open(db)
            np.testing.assert_array_equal(r.layer("augmented"), aug)
            st = r.storage_status()
            assert st["state"] == "read-only" and "read-only" in st["reason"]
            with pytest.raises(StorageError) as ei:
                r.apply_edits([RectangleEdit(Action.OCCUPY, (0, 0), (0.3, 0.3))])
            assert ei.value.status == 503 and ei.value.kind == "read-only"
            assert len(r.edits()) == 4
            r.set_robot_pose(Pose2(0, 0, 0))  # live state is not stored
            r.close()
        finally:
            remount(disk, "rw")


def test_bytes_that_are_not_utf8_are_damage_not_a_crash(tmp_path: Path) -> None:
    """A damaged page can leave any bytes in a TEXT value or in the schema itself."""
    p = tmp_path / "good.sqlite"
    good_session(p).close()
    values = tmp_path / "values.sqlite"
    shutil.copy(p, values)
    conn = sqlite3.connect(values)
    conn.execute("UPDATE edits SET author = CAST(X'ff41' AS TEXT) WHERE id = 1")
    conn.execute("UPDATE meta SET value = CAST(X'7bff7d' AS TEXT) WHERE key = 'spec'")
    conn.commit()
    conn.close()
    assert_refused_unchanged(values, "meta 'spec': not valid JSON")
    schema = tmp_path / "schema.sqlite"
    data = p.read_bytes()
    at = data.index(b"CREATE TABLE edits") + 7
    schema.write_bytes(data[:at] + b"\xff" + data[at + 1 :])
    before = digest(schema)
    with pytest.raises(InputError, match="its schema holds bytes that are not UTF-8"):
        Session.open(schema)
    with pytest.raises(InputError, match=r"schema\.sqlite: not a usable SQLite database"):
        check_database(schema)
    assert digest(schema) == before and not sidecars(schema)
