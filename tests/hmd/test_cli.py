"""``augmap hmd project`` end to end on real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from augmap.cli import app
from augmap.errors import InputError
from augmap.grid.mapio import read_map, write_map
from augmap.grid.spec import GridSpec
from augmap.hmd.mesh import up_transform

from .conftest import room

runner = CliRunner()


@pytest.fixture
def yup_mesh(tmp_path: Path) -> Path:
    """The synthetic room exported y-up (as a HoloLens would)."""
    m = room()
    m.apply_transform(np.linalg.inv(up_transform("y")))
    p = tmp_path / "room.obj"
    m.export(p)
    return p


def test_full_projection_covering_the_mesh(tmp_path: Path, yup_mesh: Path) -> None:
    out = tmp_path / "hmd.yaml"
    r = runner.invoke(
        app,
        [
            "hmd",
            "project",
            str(yup_mesh),
            "--out",
            str(out),
            "--up",
            "y",
            "--resolution",
            "0.1",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["mode"] == "full" and info["floor_z"] == pytest.approx(0.0, abs=1e-6)
    m = read_map(out)
    assert m.spec.resolution == 0.1
    assert (tmp_path / "hmd.png").is_file() and (tmp_path / "hmd.pgm").is_file()
    c = m.spec.world_to_cell([[2.5, 2.0], [1.0, 1.0]])
    assert m.data[c[0, 1], c[0, 0]] == 100  # table top
    assert m.data[c[1, 1], c[1, 0]] == 0
    assert info["occupied"] == m.counts()["occupied"]


def test_rays_with_map_and_tum_poses(tmp_path: Path, yup_mesh: Path) -> None:
    spec = GridSpec(0.05, 150, 110, (-0.7, -0.6, 0.0))
    robot = tmp_path / "robot.yaml"
    write_map(robot, np.full(spec.shape, -1, np.int8), spec)
    poses = tmp_path / "path.tum"
    # head poses in the y-up file frame: (x, up, -y_map); heading +x
    poses.write_text("0 1.0 1.6 -1.0 0 0 0 1\n1 4.5 1.6 -3.0 0 0 0 1\nbad line\n")
    out = tmp_path / "rays.yaml"
    r = runner.invoke(
        app,
        [
            "hmd",
            "project",
            str(yup_mesh),
            "--out",
            str(out),
            "--up",
            "y",
            "--map",
            str(robot),
            "--poses",
            str(poses),
            "--band",
            "0.05",
            "1.0",
            "--floor",
            "0",
            "--json",
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert info["mode"] == "rays" and info["sweeps"] == 2 and info["skipped_poses"] == 1
    m = read_map(out)
    assert m.spec == spec  # exactly the robot map's grid
    assert m.counts()["occupied"] > 200 and m.counts()["free"] > 1000


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--mode", "rays"], "needs --poses"),
        (["--mode", "lines"], "rays or full"),
        (["--floor", "low"], "--floor"),
        (["--resolution", "0.1", "--map", "m.yaml"], "not both"),
        (["--pose-frame", "camera"], "head or optical"),
        (["--up", "q"], "up axis"),
        (["--every", "0"], "--every"),
        (["--band", "1.0", "0.5"], "z_max"),
    ],
)
def test_bad_options(tmp_path: Path, yup_mesh: Path, args: list[str], match: str) -> None:
    r = runner.invoke(
        app, ["hmd", "project", str(yup_mesh), "--out", str(tmp_path / "o.yaml"), *args]
    )
    assert isinstance(r.exception, InputError), r.output
    assert match in str(r.exception)


def test_error_exit_code_and_message(tmp_path: Path) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "augmap.cli",
            "hmd",
            "project",
            str(tmp_path / "none.ply"),
            "--out",
            str(tmp_path / "o.yaml"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.returncode == 2
    assert "error:" in r.stderr and "none.ply: mesh file not found" in r.stderr
