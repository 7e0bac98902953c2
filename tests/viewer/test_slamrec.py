"""``augmap slam --mcap``: scans, poses, the growing map and the trajectory, in log time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from augmap.cli import app
from augmap.grid.mapio import read_map
from augmap.slam.evaluate import read_tum
from augmap.viewer import messages as m
from tests.nav.test_cli import run_here
from tests.slam.test_cli import _write_log

from .test_record import read_mcap


def test_slam_mcap(tmp_path: Path) -> None:
    log = tmp_path / "loop.clf"
    scans = _write_log(log, n=120)
    out = tmp_path / "out"
    rec = tmp_path / "slam.mcap"
    r = CliRunner().invoke(
        app, ["slam", str(log), "--out", str(out), "--quiet", "--mcap", str(rec)]
    )
    assert r.exit_code == 0, r.output
    topics = read_mcap(rec)
    assert len(topics["/scan"]) == len(scans)
    t0 = int(round(scans[0].timestamp * 1e9))
    assert topics["/scan"][0][0] == t0  # log time is the log's own time
    _, scan = topics["/scan"][5]
    assert len(scan.ranges) == scans[5].n_beams
    # the last pose published (as tracked online) is the final trajectory's last pose, up to
    # the final optimisation
    _, pose = topics["/robot/pose"][-1]
    _, last = read_tum(out / "trajectory.txt")[-1]
    assert np.hypot(pose.pose.position.x - last.x, pose.pose.position.y - last.y) < 0.01
    # the final map in the recording is the map written to map.yaml
    _, grid = topics["/augmap/map"][-1]
    written = read_map(out / "map.yaml")
    assert grid.column_count == written.spec.width
    occ = m.decode_grid(grid.data, grid.column_count, grid.cell_stride, 0, signed=True)
    assert occ.shape == written.spec.shape
    assert np.mean((occ == 100) == (written.data == 100)) > 0.99
    _, scene = topics["/augmap/scene"][-1]
    assert any(e.id == "plan/trajectory" for e in scene.entities)


def test_slam_mcap_wrong_suffix(tmp_path: Path, monkeypatch, capsys) -> None:
    log = tmp_path / "loop.clf"
    _write_log(log, n=10)
    code, err = run_here(
        monkeypatch, capsys, "slam", str(log), "--out", str(tmp_path / "o"),
        "--mcap", str(tmp_path / "x.bag"),
    )  # fmt: skip
    assert code == 2 and err.count("error:") == 1 and ".mcap file" in err
