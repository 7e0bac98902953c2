"""``augmap plan`` honours keep-out zones wherever they are known (merge folder, mask beside
the map, ``--keepout``), and refuses a start or goal inside one."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from augmap.grid.mapio import write_map
from augmap.grid.spec import GridSpec

from .test_cli import run_here


@pytest.fixture
def merged(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> Path:
    """An open 6 x 4 m room merged with a keep-out rectangle across its middle."""
    spec = GridSpec(0.05, 120, 80, (-1.0, 5.0, 0.0))
    robot = np.zeros(spec.shape, dtype=np.int8)
    robot[0, :] = robot[-1, :] = robot[:, 0] = robot[:, -1] = 100
    write_map(tmp_path / "robot.yaml", robot, spec, mode="trinary")
    edits = {
        "edits": [{"op": "rectangle", "action": "keepout", "points": [[0.5, 5.6], [1.5, 8.6]]}]
    }
    (tmp_path / "edits.json").write_text(json.dumps(edits))
    code, err = run_here(
        monkeypatch,
        capsys,
        "merge",
        "--robot",
        str(tmp_path / "robot.yaml"),
        "--edits",
        str(tmp_path / "edits.json"),
        "--out",
        str(tmp_path / "merge"),
    )
    assert code == 0, err
    return tmp_path / "merge"


def _plan(monkeypatch, capsys, tmp_path: Path, target: str, *extra: str) -> tuple[int, str, dict]:
    out = tmp_path / f"path{len(list(tmp_path.glob('path*.json')))}.json"
    code, err = run_here(
        monkeypatch,
        capsys,
        "plan",
        target,
        "--start",
        "-0.5,7",
        "--goal",
        "2.5,7.2",
        "--out",
        str(out),
        *extra,
    )
    doc = json.loads(out.read_text()) if out.is_file() else {}
    return code, err, doc


def _crosses(doc: dict, box=(0.5, 5.6, 1.5, 8.6)) -> bool:
    pts = np.asarray(doc["points"])
    # dense check along the polyline
    seg = [np.linspace(a, b, 50) for a, b in itertools.pairwise(pts)]
    p = np.vstack(seg)
    x0, y0, x1, y1 = box
    return bool(((p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1)).any())


def test_mask_beside_augmented_map_is_used(merged: Path, tmp_path, monkeypatch, capsys) -> None:
    code, err, doc = _plan(monkeypatch, capsys, tmp_path, str(merged / "augmented.yaml"))
    assert code == 0, err
    assert "keep-out mask" in err and doc["keepout"].endswith("keepout.yaml")
    assert doc["keepout_cells"] > 0
    assert not _crosses(doc)
    assert doc["length_m"] > 3.5  # around the zone, not the 3.0 m straight line


def test_merge_folder_and_explicit_mask(merged: Path, tmp_path, monkeypatch, capsys) -> None:
    code, err, doc = _plan(monkeypatch, capsys, tmp_path, str(merged))
    assert code == 0, err
    assert not _crosses(doc)
    code, err, doc2 = _plan(
        monkeypatch,
        capsys,
        tmp_path,
        str(merged / "augmented.yaml"),
        "--keepout",
        str(merged / "keepout.yaml"),
    )
    assert code == 0 and not _crosses(doc2)


def test_keepout_none_plans_through(merged: Path, tmp_path, monkeypatch, capsys) -> None:
    code, err, doc = _plan(
        monkeypatch, capsys, tmp_path, str(merged / "augmented.yaml"), "--keepout", "none"
    )
    assert code == 0, err
    assert "ignored" in err and _crosses(doc)


def test_goal_inside_keepout_is_refused(merged: Path, tmp_path, monkeypatch, capsys) -> None:
    out = tmp_path / "p.json"
    code, err = run_here(
        monkeypatch,
        capsys,
        "plan",
        str(merged),
        "--start",
        "-0.5,7",
        "--goal",
        "1.0,7.0",
        "--out",
        str(out),
    )
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "inside a keep-out zone" in lines[0]
    assert not out.exists()


def test_mask_of_another_grid_is_refused(merged: Path, tmp_path, monkeypatch, capsys) -> None:
    spec = GridSpec(0.1, 10, 10)
    write_map(tmp_path / "other.yaml", np.zeros(spec.shape, np.int8), spec, mode="trinary")
    out = tmp_path / "p.json"
    code, err = run_here(
        monkeypatch,
        capsys,
        "plan",
        str(merged / "augmented.yaml"),
        "--start",
        "-0.5,7",
        "--goal",
        "2.5,7.2",
        "--out",
        str(out),
        "--keepout",
        str(tmp_path / "other.yaml"),
    )
    assert code == 2 and "is not the map's" in err
