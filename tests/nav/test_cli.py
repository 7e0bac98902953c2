"""``augmap plan`` end to end through the real console script, on real and written maps."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from augmap.grid.mapio import read_map, write_map
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams, build_costmap

AUGMAP = [sys.executable, "-m", "augmap.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    """The real console entry point in a fresh interpreter."""
    return subprocess.run(
        [*AUGMAP, *args], check=False, capture_output=True, text=True, timeout=120
    )


def run_here(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *args: str
) -> tuple[int, str]:
    """The same entry point (augmap.cli.main) in this process: exit code and stderr."""
    from augmap.cli import main

    monkeypatch.setattr(sys, "argv", ["augmap", *args])
    with pytest.raises(SystemExit) as e:
        main()
    code = e.value.code if isinstance(e.value.code, int) else 1
    return code, capsys.readouterr().err


def far_free_pair(data: np.ndarray, spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """Two far-apart free cells of the largest free component, as map-frame points, each with
    0.3 m of free space around it (beyond the default robot radius, so not blocked)."""
    free = data == 0
    lab, _ = ndimage.label(free)
    biggest = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    clear = ndimage.distance_transform_edt(free) * spec.resolution > 0.3
    iy, ix = np.nonzero((lab == biggest) & clear)
    a = int(np.argmin(ix + iy))
    b = int(np.argmax(ix + iy))
    pts = spec.cell_to_world(np.array([[ix[a], iy[a]], [ix[b], iy[b]]]))
    return pts[0], pts[1]


@pytest.mark.slow
def test_plan_on_willow_garage(dataset: Callable[..., Path], tmp_path: Path) -> None:
    yaml_path = dataset("maps", "willow_garage", "willow-2010-02-18-0.10.yaml")
    m = read_map(yaml_path)
    s, g = far_free_pair(m.data, m.spec)
    out = tmp_path / "path.json"
    r = run(
        "plan",
        str(yaml_path),
        "--start",
        f"{s[0]},{s[1]}",
        "--goal",
        f"{g[0]},{g[1]}",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    for key in ("length_m", "cost", "cells", "points", "expanded", "time_s"):
        assert key in doc
    cells = np.array(doc["cells"])
    assert doc["length_m"] > 20.0
    assert doc["length_m"] <= doc["raw_length_m"] + 1e-9
    assert doc["expanded"] > len(cells)
    np.testing.assert_allclose(doc["points"], m.spec.cell_to_world(cells))
    assert (tmp_path / "path.png").stat().st_size > 1000
    # every cell the smoothed polyline crosses is free in the trinary map
    from augmap.nav.astar import AStarConfig, path_cost

    cost = build_costmap(m.data, m.spec)
    assert np.isfinite(path_cost(cells, cost, m.spec, AStarConfig()))
    # inflation keeps the path off the walls
    out2 = tmp_path / "inflated.json"
    r = run(
        "plan",
        str(yaml_path),
        "--start",
        f"{s[0]},{s[1]}",
        "--goal",
        f"{g[0]},{g[1]}",
        "--robot-radius",
        "0.2",
        "--inflation-radius",
        "0.6",
        "--no-smooth",
        "--out",
        str(out2),
    )
    assert r.returncode == 0, r.stderr
    doc2 = json.loads(out2.read_text())
    c2 = np.array(doc2["cells"])
    inflated = build_costmap(m.data, m.spec, CostmapParams(robot_radius=0.2, inflation_radius=0.6))
    assert (inflated[c2[:, 1], c2[:, 0]] < 253).all()
    assert doc2["smoothed"] is False
    assert doc2["length_m"] == doc2["raw_length_m"]


def small_map(tmp_path: Path) -> Path:
    spec = GridSpec(0.1, 40, 20, origin=(-1.0, -1.0, 0.0))
    data = np.zeros(spec.shape, np.int8)
    data[:, 20] = 100
    data[15:, 20] = 0  # a door at the top of the wall
    data[:3, :3] = -1
    return write_map(tmp_path / "m.yaml", data, spec)


def test_plan_small_map_and_png(tmp_path: Path) -> None:
    y = small_map(tmp_path)
    out = tmp_path / "out" / "p.json"
    r = run("plan", str(y), "--start", "-0.5,-0.5", "--goal", "2.5,-0.5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    cells = np.array(doc["cells"])
    assert cells[0].tolist() == [5, 5]
    assert cells[-1].tolist() == [35, 5]
    assert max(c[1] for c in doc["cells"]) >= 15  # through the door
    assert out.with_suffix(".png").exists()


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--start", "-0.5", "--goal", "2.5,-0.5"], "--start: expected X,Y in metres, got '-0.5'"),
        (["--start", "a,b", "--goal", "2.5,-0.5"], "--start: expected X,Y"),
        (["--start", "-0.5,-0.5", "--goal", "9,9"], "goal (9.000, 9.000) m is outside the map"),
        (["--start", "-0.85,-0.85", "--goal", "2.5,-0.5"], "cost 255, unknown"),
        (["--start", "1.05,-0.5", "--goal", "2.5,-0.5"], "cost 254, lethal"),
        (["--start", "-0.5,-0.5", "--goal", "2.5,-0.5", "--connectivity", "6"], "connectivity"),
    ],
)
def test_plan_errors_are_one_clear_line(
    tmp_path: Path,
    args: list[str],
    words: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    y = small_map(tmp_path)
    code, err = run_here(
        monkeypatch, capsys, "plan", str(y), *args, "--out", str(tmp_path / "p.json")
    )
    assert code == 2
    assert err.startswith("error: ")
    assert words in err
    assert not (tmp_path / "p.json").exists()


def test_plan_unreachable_from_the_console_script(tmp_path: Path) -> None:
    spec = GridSpec(0.1, 20, 10)
    data = np.zeros(spec.shape, np.int8)
    data[:, 10] = 100
    y = write_map(tmp_path / "closed.yaml", data, spec)
    r = run(
        "plan", str(y), "--start", "0.5,0.5", "--goal", "1.5,0.5", "--out", str(tmp_path / "p.json")
    )
    assert r.returncode == 2
    assert r.stderr.startswith("error: goal cell (15, 5) is unreachable")


def test_plan_missing_map(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = run_here(
        monkeypatch,
        capsys,
        "plan",
        str(tmp_path / "nope.yaml"),
        "--start",
        "0,0",
        "--goal",
        "1,1",
        "--out",
        str(tmp_path / "p.json"),
    )
    assert code == 2
    assert "nope.yaml" in err
