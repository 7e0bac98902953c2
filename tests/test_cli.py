"""The `augmap` command on real and written maps (the real console script, in a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from augmap import __version__
from augmap.grid.mapio import read_map, write_map
from augmap.grid.spec import GridSpec

AUGMAP = [sys.executable, "-m", "augmap.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*AUGMAP, *args], capture_output=True, text=True, timeout=120, check=False
    )


def test_version() -> None:
    r = run("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"augmap {__version__}"


def test_map_info_json_on_willow(dataset: Any) -> None:
    path = dataset("maps", "willow_garage", "willow-2010-02-18-0.10.yaml")
    r = run("map", "info", str(path), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    m = read_map(path)
    assert info["width"] == 566 and info["height"] == 608 and info["resolution"] == 0.1
    assert info["origin"] == [0.0, 0.0, 0.0]
    # independently of the reader: count the PGM pixels under nav2's trinary thresholds
    px = np.asarray(Image.open(m.image_path)).astype(np.float64)
    occ = 1 - px / 255
    assert info["occupied"] == int((occ > 0.65).sum())
    assert info["free"] == int((occ < 0.196).sum())
    assert info["unknown"] == px.size - info["free"] - info["occupied"]


def test_convert_and_show(tmp_path: Path) -> None:
    data = np.array([[-1, 0, 100], [30, 70, 0]], dtype=np.int8)
    src = write_map(tmp_path / "in.yaml", data, GridSpec(0.05, 3, 2), mode="raw")
    r = run("map", "convert", str(src), str(tmp_path / "out.yaml"), "--mode", "trinary")
    assert r.returncode == 0, r.stderr
    out = read_map(tmp_path / "out.yaml")
    # raw 30 -> unknown (between 25 and 65), 70 -> occupied
    assert out.data.tolist() == [[-1, 0, 100], [-1, 100, 0]]
    r = run("map", "show", str(src), "--out", str(tmp_path / "m.png"))
    assert r.returncode == 0 and (tmp_path / "m.png").stat().st_size > 0
    r = run("map", "info", str(src))
    assert "3 x 2 cells" in r.stdout and "free 2, occupied 1, unknown 1" in r.stdout


@pytest.mark.parametrize("bad", ["missing.yaml", "broken"])
def test_bad_input_gives_one_clear_line(tmp_path: Path, bad: str) -> None:
    p = tmp_path / "broken.yaml"
    p.write_text(
        "image: x.pgm\nresolution: 0.05\norigin: [0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.2\n"
    )
    target = tmp_path / bad if bad == "missing.yaml" else p
    r = run("map", "info", str(target))
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and str(target) in r.stderr
    assert "Traceback" not in r.stderr


def test_convert_rejects_unknown_mode(tmp_path: Path) -> None:
    src = write_map(tmp_path / "in.yaml", np.zeros((2, 2), np.int8), GridSpec(0.05, 2, 2))
    r = run("map", "convert", str(src), str(tmp_path / "o.yaml"), "--mode", "fancy")
    assert r.returncode != 0 and "--mode" in r.stderr
