"""``augmap serve`` refuses what would go wrong later: a port in use, a session on another map."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np

from augmap.grid.mapio import write_map
from augmap.grid.spec import GridSpec
from augmap.session import Session

from .conftest import SPEC, ServerProcess, free_port, room


def serve(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "augmap.cli", "serve", "--log-level", "warning", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def one_error(r: subprocess.CompletedProcess[str]) -> str:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr and "augmap serve: http" not in r.stderr
    return lines[0]


def listening(port: int) -> socket.socket:
    s = socket.socket()
    s.bind(("127.0.0.1", port))
    s.listen(1)
    return s


def test_port_in_use_is_one_error_line_before_the_banner(tmp_path: Path, map_yaml: Path) -> None:
    port = free_port()
    with listening(port):
        db = tmp_path / "s.sqlite"
        line = one_error(
            serve(["--map", str(map_yaml), "--db", str(db), "--port", str(port)], tmp_path)
        )
        assert f"--port {port}" in line and "already in use" in line, line
    # the session it had opened was closed: the database serves again at once
    sp = ServerProcess(["--db", str(db)], tmp_path)
    try:
        assert httpx.get(sp.url + "/api/map").json()["spec"]["width"] == SPEC.width
    finally:
        sp.stop()


def test_foxglove_port_in_use_is_one_error_line(tmp_path: Path, map_yaml: Path) -> None:
    fox = free_port()
    with listening(fox):
        args = ["--map", str(map_yaml), "--port", str(free_port()), "--foxglove"]
        line = one_error(serve([*args, "--foxglove-port", str(fox)], tmp_path))
    assert f"--foxglove-port {fox}" in line and "already in use" in line, line


def session_with_edit(db: Path) -> None:
    s = Session(SPEC, db=db)
    s.set_robot_map(room(), SPEC)
    s.apply_edits([{"op": "rectangle", "action": "keepout", "points": [[0.5, 0.5], [1, 1]]}], "t")
    s.close()


def test_resuming_on_another_grid_is_refused_naming_both(tmp_path: Path) -> None:
    db = tmp_path / "s.sqlite"
    session_with_edit(db)
    other = GridSpec(0.05, 120, 60, (-3.0, -0.5, 0.0), "map")  # the building grew west
    d = np.zeros(other.shape, dtype=np.int8)
    d[:, 40:] = room()
    big = write_map(tmp_path / "big.yaml", d, other)
    line = one_error(serve(["--map", str(big), "--db", str(db), "--port", "1"], tmp_path))
    assert "80 x 60 cells of 0.05 m, origin (-1, -0.5, 0)" in line, line
    assert "120 x 60 cells of 0.05 m, origin (-3, -0.5, 0)" in line, line
    assert "--rehome" in line and "1 edit(s)" in line
    s = Session.open(db)  # untouched
    assert s.spec == SPEC
    s.close()

    sp = ServerProcess(["--map", str(big), "--db", str(db), "--rehome"], tmp_path)
    try:
        info = httpx.get(sp.url + "/api/map").json()
        assert info["spec"]["width"] == 120 and info["spec"]["origin"][0] == -3.0
        edits = httpx.get(sp.url + "/api/edits").json()["edits"]
        assert [e["points"] for e in edits] == [[[0.5, 0.5], [1.0, 1.0]]]  # kept in metres
        keep = httpx.get(sp.url + "/api/layers/keepout.json").json()
        ix, iy = other.world_to_cell(np.array([[0.75, 0.75]]))[0]
        assert keep["data"][iy * 120 + ix] == 100  # drawn where it was in the map frame
    finally:
        sp.stop()
    log = sp.log.read_text()
    assert "--rehome: the session in" in log and "moved from 80 x 60 cells" in log, log


def test_resuming_on_other_cells_of_the_same_grid(tmp_path: Path, map_yaml: Path) -> None:
    db = tmp_path / "s.sqlite"
    session_with_edit(db)
    d = room()
    d[20:30, 20:30] = 100  # a new obstacle
    changed = write_map(tmp_path / "changed.yaml", d, SPEC)
    line = one_error(serve(["--map", str(changed), "--db", str(db), "--port", "1"], tmp_path))
    assert "differs from the robot map" in line and "100 of 4800 cells" in line, line
    # the session's own map resumes silently, without a new version
    s = Session.open(db)
    v = s.version
    s.close()
    sp = ServerProcess(["--map", str(map_yaml), "--db", str(db)], tmp_path)
    try:
        assert httpx.get(sp.url + "/api/map").json()["version"] == v
    finally:
        sp.stop()
    sp = ServerProcess(["--map", str(changed), "--db", str(db), "--rehome"], tmp_path)
    try:
        robot = httpx.get(sp.url + "/api/layers/robot.json").json()["data"]
        assert robot[25 * SPEC.width + 25] == 100
        assert len(httpx.get(sp.url + "/api/edits").json()["edits"]) == 1
    finally:
        sp.stop()
    assert "100 cells changed, same grid" in sp.log.read_text()


def test_rehome_needs_a_session_and_a_map(tmp_path: Path, map_yaml: Path) -> None:
    line = one_error(serve(["--map", str(map_yaml), "--rehome", "--port", "1"], tmp_path))
    assert "--rehome" in line and "give both" in line
