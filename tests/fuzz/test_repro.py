"""Every input of ../shared/repro/ found by fuzzing a file reader ends in one clear error.

Each folder holds an input that once crashed, hung or exhausted memory, and the command that
reproduced it (``SIGNATURE.txt``). Run as written, in a copy of the folder, the command must end
with exit code 2 and exactly one ``error:`` line naming the file, never a traceback. The damaged
session databases of ``corrupt-db/`` go through ``augmap serve --db`` the same way. They are
examples of families: tests/fuzz/test_readers.py and bench/fuzz.py cover the families;
``server/`` (requests to a running server) is tests/server/test_hardening.py's.
"""

from __future__ import annotations

import shlex
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from augmap.datasets import datasets_dir
from tests.fuzz.cli import run_cli

READER_FAMILIES = (
    "carmen",
    "carmen_slam",
    "map",
    "mesh",
    "poses",
    "relations",
    "world",
    "edits",
)
#: folders of ../shared/repro and the test that runs them
COVERED = {*READER_FAMILIES, "corrupt-db", "server"}


def _repro_root() -> Path | None:
    d = datasets_dir()
    for c in ([d.parent / "repro"] if d is not None else []) + [Path("/work/shared/repro")]:
        if c.is_dir():
            return c
    return None


ROOT = _repro_root()
FOLDERS = (
    sorted(p.parent for fam in READER_FAMILIES for p in (ROOT / fam).glob("*/SIGNATURE.txt"))
    if ROOT is not None
    else []
)
DATABASES = sorted((ROOT / "corrupt-db").glob("*.sqlite")) if ROOT is not None else []


def _command(folder: Path) -> list[str]:
    for line in (folder / "SIGNATURE.txt").read_text().splitlines():
        if line.startswith("cli repro:"):
            cmd = line.split(":", 1)[1].split(":", 1)[1].strip()  # "in this folder: augmap ..."
            argv = shlex.split(cmd)
            assert argv[0] == "augmap"
            return argv[1:]
    raise AssertionError(f"{folder}: SIGNATURE.txt has no cli repro line")


@pytest.mark.skipif(ROOT is None, reason="../shared/repro is absent on this machine")
@pytest.mark.parametrize("folder", FOLDERS, ids=[f"{p.parent.name}/{p.name}" for p in FOLDERS])
def test_repro_ends_in_one_error_line(folder: Path, tmp_path: Path) -> None:
    work = tmp_path / folder.name
    shutil.copytree(folder, work)
    for p in work.rglob("*"):
        p.chmod(0o644 if p.is_file() else 0o755)
    ended = run_cli(_command(folder), cwd=work)
    assert ended.one_clear_error(), ended.describe()
    msg = ended.error_lines[0]
    names = [p.name for p in work.iterdir() if p.name != "SIGNATURE.txt"]
    assert any(n in msg for n in names), f"the error names none of {names}: {msg}"
    assert len(msg) < 600, msg


@pytest.mark.skipif(ROOT is None, reason="../shared/repro is absent on this machine")
@pytest.mark.parametrize("family", READER_FAMILIES)
def test_repro_through_the_console_script(family: str, tmp_path: Path) -> None:
    """The first folder of each family through the installed console script (a real process)."""
    assert ROOT is not None
    folders = sorted(p.parent for p in (ROOT / family).glob("*/SIGNATURE.txt"))
    if not folders:
        pytest.skip(f"no {family} folders")
    work = tmp_path / "w"
    shutil.copytree(folders[0], work)
    for p in work.rglob("*"):
        p.chmod(0o644 if p.is_file() else 0o755)
    r = subprocess.run(
        [sys.executable, "-m", "augmap.cli", *_command(folders[0])],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.returncode == 2 and len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    names = [p.name for p in work.iterdir() if p.name != "SIGNATURE.txt"]
    assert any(n in errors[0] for n in names), errors[0]


@pytest.mark.skipif(ROOT is None, reason="../shared/repro is absent on this machine")
def test_every_repro_folder_is_run() -> None:
    """A new family of recorded failures is not silently left out of these tests."""
    assert ROOT is not None
    found = {p.name for p in ROOT.iterdir() if p.is_dir()}
    assert found <= COVERED, f"repro folders no test runs: {sorted(found - COVERED)}"
    assert FOLDERS and DATABASES


@pytest.fixture
def taken_port() -> Iterator[int]:
    """A loopback port held open: a server that got past the database could not start on it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        yield int(s.getsockname()[1])


@pytest.mark.skipif(ROOT is None, reason="../shared/repro is absent on this machine")
@pytest.mark.parametrize("db", DATABASES, ids=[p.stem for p in DATABASES])
def test_damaged_database_ends_in_one_error_line(db: Path, tmp_path: Path, taken_port: int) -> None:
    work = tmp_path / db.name
    shutil.copy(db, work)
    work.chmod(0o644)
    before = work.read_bytes()
    ended = run_cli(["serve", "--db", work.name, "--port", str(taken_port)], cwd=tmp_path)
    assert ended.one_clear_error(), ended.describe()
    msg = ended.error_lines[0]
    assert work.name in msg and "damaged session database" in msg, msg
    assert work.read_bytes() == before, "a failed open changed the database"
