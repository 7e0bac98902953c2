"""``augmap merge`` end to end on a real map: files written, values consistent, errors named."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from augmap.grid.mapio import read_map, write_map
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams, build_costmap, costmap_to_occupancy_grid

EDITS = {
    "edits": [
        {"op": "rectangle", "action": "occupy", "points": [[5, 5], [8, 7]], "author": "ann"},
        {"op": "line", "action": "occupy", "points": [[-5, 0], [15, 2]], "thickness": 0.2},
        {"op": "polygon", "action": "keepout", "points": [[10, 10], [14, 10], [12, 14]]},
        {"op": "circle", "action": "free", "center": [20, 20], "radius": 1.5},
    ]
}


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "augmap.cli", *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_merge_real_map(tmp_path: Path, dataset: Callable[..., Path]) -> None:
    robot = dataset("maps", "willow_garage", "willow-2010-02-18-0.10.yaml")
    m = read_map(robot)
    hmd = np.full(m.spec.shape, -1, np.int8)
    hmd[100:110, 200:260] = 100  # a table top the LiDAR missed
    hmd_spec = GridSpec(m.spec.resolution, m.spec.width, m.spec.height, m.spec.origin)
    write_map(tmp_path / "hmd.yaml", hmd, hmd_spec)
    edits = tmp_path / "EDITS.json"
    edits.write_text(json.dumps(EDITS))
    objects = tmp_path / "OBJECTS.json"
    objects.write_text(
        json.dumps(
            {
                "objects": [
                    {
                        "id": "t1",
                        "class_name": "table",
                        "polygon": [[30, 30], [31, 30], [31, 31], [30, 31]],
                        "action": "occupy",
                    },
                    {
                        "id": "s1",
                        "class_name": "stairs",
                        "polygon": [[40, 40], [42, 40], [42, 42]],
                        "action": "keepout",
                    },
                ]
            }
        )
    )
    out = tmp_path / "out"
    r = run(
        "merge",
        "--objects",
        str(objects),
        "--robot",
        str(robot),
        "--hmd",
        str(tmp_path / "hmd.yaml"),
        "--edits",
        str(edits),
        "--robot-radius",
        "0.2",
        "--inflation-radius",
        "0.5",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    for name in (
        "augmented.yaml",
        "augmented.pgm",
        "costmap.yaml",
        "costmap.png",
        "keepout.yaml",
        "keepout.pgm",
        "keepout_filter_info.yaml",
        "merged.png",
        "provenance.png",
        "stats.json",
    ):
        assert (out / name).is_file(), name
    aug = read_map(out / "augmented.yaml")
    assert aug.spec == m.spec
    assert (aug.data[100:110, 200:260] == 100).all()  # the HMD obstacle is in the map
    cx, cy = int(6.5 / 0.1), int(6.0 / 0.1)
    assert aug.data[cy, cx] == 100  # the drawn rectangle
    keep = read_map(out / "keepout.yaml")
    assert keep.data[int(11 / 0.1), int(12 / 0.1)] == 100 and keep.data[0, 0] == 0
    cost = read_map(out / "costmap.yaml")
    expected = build_costmap(aug.data, aug.spec, CostmapParams(0.2, 0.5), keep.data == 100)
    np.testing.assert_array_equal(cost.data, costmap_to_occupancy_grid(expected))
    stats = json.loads((out / "stats.json").read_text())
    assert stats["edits"] == 4 and stats["provenance"]["hmd"] > 0
    assert stats["provenance"]["human"] > 0 and stats["provenance"]["objects"] == 100
    assert stats["objects"] == 2 and keep.data[int(40.5 / 0.1), int(41.5 / 0.1)] == 100
    info = yaml.safe_load((out / "keepout_filter_info.yaml").read_text())
    assert info["costmap_filter_info_server"]["ros__parameters"]["type"] == 0


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        (
            {
                "edits": [
                    EDITS["edits"][0],
                    {"op": "circle", "action": "occupy", "center": [0, 0], "radius": -2},
                ]
            },
            r"EDITS.json: edits\[1\]: field 'radius'",
        ),
        (
            {"edits": [{"op": "circle", "action": "occupy", "center": [500, 500], "radius": 1}]},
            r"edits\[0\]: the circle edit covers no cell of the map",
        ),
    ],
)
def test_merge_bad_edits_exit_2(
    tmp_path: Path, dataset: Callable[..., Path], doc: dict[str, object], message: str
) -> None:
    import re

    robot = dataset("maps", "willow_garage", "willow-2010-02-18-0.10.yaml")
    edits = tmp_path / "EDITS.json"
    edits.write_text(json.dumps(doc))
    r = run("merge", "--robot", str(robot), "--edits", str(edits), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert re.search(message, r.stderr), r.stderr
    assert not (tmp_path / "o" / "augmented.yaml").exists()


def test_merge_bad_policy(tmp_path: Path, dataset: Callable[..., Path]) -> None:
    robot = dataset("maps", "willow_garage", "willow-2010-02-18-0.10.yaml")
    r = run("merge", "--robot", str(robot), "--policy", "loudest", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "unknown merge policy 'loudest'" in r.stderr
