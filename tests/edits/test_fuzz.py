"""The EDITS.json reader under fuzzing: mutated real edit files end in InputError or a valid
session, never another exception, a hang or a crash; the recorded crashes via the CLI."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from augmap.edits.ops import load_edits_file, parse_edits
from augmap.errors import InputError
from augmap.grid.spec import GridSpec
from augmap.jsonio import loads_bounded
from augmap.session import Session

REPRO = Path("/work/shared/repro/edits")
SPEC = GridSpec(0.05, 80, 60, (-1.0, -0.5, 0.0))


def real_edit_files() -> list[bytes]:
    """EDITS.json as augmap writes them: a session's log (the server's export and
    ``/api/edits``), one edit of every op and action, and the folders of recorded crashes."""
    s = Session(SPEC)
    s.set_robot_map(np.zeros(SPEC.shape, dtype=np.int8))
    s.apply_edits(
        {
            "edits": [
                {"op": "cells", "action": "occupy", "points": [[0.1, 0.1], [0.2, 0.3]]},
                {
                    "op": "stroke",
                    "action": "free",
                    "points": [[0, 0], [1.5, 0.7], [2.0, 2.0]],
                    "width": 0.15,
                },
                {"op": "line", "action": "occupy", "points": [[0, 1], [2, 1]], "thickness": 0.05},
                {"op": "polygon", "action": "unknown", "points": [[0, 0], [1, 0], [0.5, 1]]},
                {"op": "rectangle", "action": "keepout", "points": [[1, 1], [1.6, 1.8]]},
                {"op": "circle", "action": "clear", "center": [2, 2], "radius": 0.4},
            ]
        },
        author="fuzz",
    )
    s.undo()
    seeds = [
        json.dumps({"edits": s.edits(include_undone=True)}, indent=1).encode(),
        json.dumps({"edits": s.edits()}).encode(),
        json.dumps(s.edits()).encode(),
    ]
    if REPRO.is_dir():
        seeds += [p.read_bytes() for p in sorted(REPRO.glob("*/edits.json"))]
    return seeds


SEEDS = real_edit_files()
TOKENS = [
    b"NaN",
    b"Infinity",
    b"-Infinity",
    b"1e308",
    b"-1e308",
    b"1e999",
    b"18446744073709551616",
    b"9" * 50,
    b"-0.0",
    b"0",
    b"null",
    b"true",
    b'"\\ud800"',
    b'"x"',
    b"[" * 3000,
    b"{}",
    b"[]",
    b"\x85",
    b"\xff\xfe",
    b'"op": "circle"',
    b'"radius": 0',
    b'"points": []',
]


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    data = bytearray(draw(st.sampled_from(SEEDS)))
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.integers(0, 4))
        pos = draw(st.integers(0, max(0, len(data))))
        if kind == 0 and data:  # flip a byte
            i = min(pos, len(data) - 1)
            data[i] = draw(st.integers(0, 255))
        elif kind == 1:  # splice a token over a number or anywhere
            tok = draw(st.sampled_from(TOKENS))
            end = pos
            while end < len(data) and data[end : end + 1] in b"0123456789.-e":
                end += 1
            data[pos:end] = tok
        elif kind == 2:  # truncate
            del data[pos:]
        elif kind == 3 and data:  # duplicate a slice
            j = draw(st.integers(pos, len(data)))
            data[pos:pos] = data[pos:j]
        else:  # delete a slice
            j = draw(st.integers(pos, min(len(data), pos + 40)))
            del data[pos:j]
    return bytes(data)


@settings(
    max_examples=250,
    deadline=3000,  # a hang shows up as a deadline error
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=True,
)
@given(mutated())
def test_fuzzed_edit_files_end_in_input_error(tmp_path_factory: Any, data: bytes) -> None:
    p = tmp_path_factory.mktemp("fuzz") / "edits.json"
    p.write_bytes(data)
    try:
        parsed = load_edits_file(p)
    except InputError as e:
        msg = str(e)
        assert str(p) in msg and "\n" not in msg and len(msg) < 2000
        return
    s = Session(SPEC)  # as `augmap merge` does
    try:
        s.apply_edits(parsed, author="fuzz")
    except InputError as e:
        assert "\n" not in str(e)


JSONISH = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([-0.0, 1e308, 2.0**64, 5e-324])
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=20,
)
OP = st.sampled_from(["cells", "stroke", "line", "polygon", "rectangle", "circle", "blob"])
NUM = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(2**70), 2**70) | JSONISH
POINTS = st.lists(st.lists(NUM, min_size=0, max_size=3), max_size=6) | JSONISH


OBJECT_SESSION = Session(SPEC)


@settings(max_examples=300, deadline=3000, derandomize=True)
@given(
    st.fixed_dictionaries(
        {"op": OP, "action": st.sampled_from(["occupy", "free", "keepout", "x"])},
        optional={
            "points": POINTS,
            "center": st.lists(NUM, max_size=3),
            "radius": NUM,
            "width": NUM,
            "thickness": NUM,
            "author": JSONISH,
        },
    )
)
def test_edit_objects_end_in_input_error(edit: dict[str, Any]) -> None:
    with contextlib.suppress(InputError):
        OBJECT_SESSION.apply_edits(parse_edits({"edits": [edit]}), author="fuzz")


def test_bounded_json_limits() -> None:
    with pytest.raises(InputError, match="nested deeper than 64"):
        loads_bounded(b"[" * 100_000 + b"]" * 100_000, "f")
    with pytest.raises(InputError, match=r"byte 3 \(0x85, on line 1\) is not UTF-8 text"):
        loads_bounded(b"[1,\x85]", "f")
    with pytest.raises(InputError, match=r"field 'a\.1'.*too large"):
        loads_bounded(b'{"a": [0, 1e400]}', "f")
    with pytest.raises(InputError, match="field 'author' holds a lone UTF-16 surrogate"):
        loads_bounded(b'{"author": "\\ud800"}', "f")
    with pytest.raises(InputError, match="exceed the limit of 10 bytes"):
        loads_bounded(b"[" + b"1," * 10 + b"1]", "f", max_bytes=10)
    with pytest.raises(InputError, match="50 digits"):
        loads_bounded(b"[" + b"7" * 50 + b"]", "f")
    assert loads_bounded(b'\xef\xbb\xbf{"a": "\\ud83d\\ude00"}', "f") == {"a": "\U0001f600"}


def _repro_dirs() -> list[Path]:
    return sorted(p for p in REPRO.glob("*") if (p / "edits.json").is_file())


def run_main(args: list[str], cwd: Path, monkeypatch: Any, capsys: Any) -> tuple[int, str]:
    """``augmap ARGS`` through the console entry point, in this process: (exit code, stderr)."""
    from augmap.cli import main

    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", ["augmap", *args])
    code = 0
    try:
        main()
    except SystemExit as e:
        code = int(e.code or 0)
    return code, capsys.readouterr().err


@pytest.mark.skipif(not REPRO.is_dir(), reason=f"{REPRO} is not on this machine")
def test_recorded_crashes_end_in_one_error_line_via_the_cli(
    tmp_path: Path, monkeypatch: Any, capsys: Any
) -> None:
    dirs = _repro_dirs()
    assert dirs
    for d in dirs:
        args = ["merge", "--robot", "aux_robot.yaml", "--edits", "edits.json"]
        code, err = run_main([*args, "--out", str(tmp_path / d.name)], d, monkeypatch, capsys)
        lines = err.strip().splitlines()
        assert code == 2, (d.name, code, err[-1000:])
        assert len(lines) == 1 and lines[0].startswith("error: edits.json: "), (d.name, err)
        assert len(lines[0]) < 600, d.name
    # and one in a process of its own (the recorded one died with SIGSEGV)
    d = next((x for x in dirs if "died" in x.name), dirs[-1])
    p = subprocess.run(
        [sys.executable, "-m", "augmap.cli", *args, "--out", str(tmp_path / "proc")],
        cwd=d,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "COLUMNS": "200"},
        check=False,
    )
    assert p.returncode == 2 and p.stderr.startswith("error: edits.json: "), p.stderr[-1000:]
    assert len(p.stderr.strip().splitlines()) == 1
