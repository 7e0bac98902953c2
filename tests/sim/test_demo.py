"""The demo loop end to end (short), its metrics' fixed structure, and its error paths."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from augmap.sim.demo import METRIC_KEYS, DemoConfig, run_demo
from augmap.sim.mapping import MappingConfig, free_iou
from augmap.sim.patrol import PatrolConfig
from augmap.sim.scenarios import classroom


def test_free_iou_against_the_truth() -> None:
    w = classroom()
    spec = w.grid_spec(0.05)
    gt = w.ground_truth(spec)
    assert free_iou(gt.occupancy, gt) == 1.0
    # a LiDAR-like map: the table tops are free
    lidar_like = gt.occupancy.copy()
    for t in ("table_1", "table_2"):
        lidar_like[gt.object_mask(t)] = 0
    iou = free_iou(lidar_like, gt)
    assert 0.9 < iou < 1.0
    unexplored = np.full(spec.shape, -1, dtype=np.int8)
    assert free_iou(unexplored, gt) == 0.0


def test_cli_rejects_a_bad_world_file(tmp_path: Path) -> None:
    bad = tmp_path / "w.yaml"
    bad.write_text("format: 1\nroom: {size: [4, 3]}\nobjects:\n  - {id: a, class: b}\n")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "augmap.cli",
            "demo",
            "--world",
            str(bad),
            "--out",
            str(tmp_path / "o"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert p.returncode == 2
    assert "error:" in p.stderr and str(bad) in p.stderr and "objects[0].shape" in p.stderr
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_demo_needs_a_patrol(tmp_path: Path) -> None:
    from augmap.errors import InputError
    from augmap.sim.world import load_world

    p = tmp_path / "w.yaml"
    p.write_text("format: 1\nroom: {size: [4, 3]}\nrobot: {start: [1, 1, 0]}\n")
    with pytest.raises(InputError, match=r"robot\.patrol"):
        run_demo(load_world(p), DemoConfig(out=tmp_path / "o", trials=2))


@pytest.mark.slow
def test_short_demo_writes_sane_metrics_and_outputs(tmp_path: Path) -> None:
    cfg = DemoConfig(
        seed=1,
        trials=1,
        out=tmp_path,
        mapping=MappingConfig(max_time=14.0, eval_period=2.0),
        patrol=PatrolConfig(trial_timeout=40.0),
    )
    res = run_demo(classroom(), cfg)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(m) == set(METRIC_KEYS)
    for key, sub in METRIC_KEYS.items():
        if sub:
            assert set(m[key]) == set(sub), key
    iou = m["map_iou"]
    assert all(0.0 <= v <= 1.0 for v in iou.values())
    assert iou["robot_only"] < iou["robot_hmd"] <= iou["all"] + 1e-9
    assert iou["robot_only"] < iou["all"] - 0.03  # table tops and glass
    assert m["object_iou"] and all(0.0 <= v <= 1.0 for v in m["object_iou"].values())
    for model in ("pinhole", "angle"):
        pe = m["object_position_error_m"][model]
        assert set(pe) == {"mean", "max"}
        assert pe["mean"] is None or 0.0 <= pe["mean"] <= pe["max"] < 1.0
    assert 0.0 <= m["slam_ate_m"] < 0.3
    nav = m["navigation"]
    assert nav["trials"] == 1 and 0 <= nav["reached_goal"] <= 1
    assert nav["avoided"] <= nav["pedestrian_encounters"]
    assert set(nav["replan_time_s"]) == {"median", "p95"}
    # the robot's loop, measured (not 1 / dt)
    assert m["timing"]["loop_hz"] > 0 and m["timing"]["loop_ms_p95"] > 0
    assert 1000.0 / m["timing"]["loop_hz"] <= m["timing"]["loop_ms_p95"] * 1.5
    assert nav["collisions"] == sum(nav["collisions_by_kind"].values())
    assert m["timing"]["realtime_factor"] > 0
    assert set(m["mapping_time_s"]) == {"robot_only", "collaborative"}
    # every null figure says why it is null
    nulls = [
        f"{a}.{b}" for a, sec in m.items() if isinstance(sec, dict) and a != "null_reasons"
        for b, v in sec.items() if v is None
    ]  # fmt: skip
    assert set(nulls) <= set(m["null_reasons"]), (nulls, m["null_reasons"])
    assert all(isinstance(r, str) and len(r) > 10 for r in m["null_reasons"].values())
    assert m["events"]["scripted_changes"] == 3
    for name in (
        "report.html",
        "robot.yaml",
        "robot.pgm",
        "hmd.yaml",
        "augmented.yaml",
        "costmap.yaml",
        "keepout.yaml",
        "ablation.png",
        "merged.png",
        "semantic.png",
        "paths.png",
        "objects.geojson",
        "events.jsonl",
        "collisions.jsonl",
        "session.sqlite",
    ):
        assert (tmp_path / name).exists(), name
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 8 and "0.973" in html
    # the HMD layer holds table tops the robot map does not: table_1's centre
    spec = res.mapping.spec
    c = spec.world_to_cell([[2.2, 2.1]])[0]
    assert res.mapping.robot[c[1], c[0]] < 65
    geo = json.loads((tmp_path / "objects.geojson").read_text())
    assert geo["type"] == "FeatureCollection" and geo["features"]
    # the saved session reopens with the same augmented map
    from augmap.session import Session

    with Session.open(tmp_path / "session.sqlite") as s:
        assert np.array_equal(s.layer("augmented"), res.mapping.session.layer("augmented"))
    assert math.isfinite(res.wall_time)
    _check_run_mcap(tmp_path / "run.mcap", res)


def _check_run_mcap(path: Path, res: Any) -> None:
    """run.mcap decodes with its own schemas and holds the run: maps, scans, plans, people, log."""
    from tests.viewer.test_record import read_mcap

    topics = read_mcap(path)
    spec = res.mapping.spec
    _, grid = topics["/augmap/map"][-1]
    assert grid.column_count == spec.width
    assert len(grid.data) // (grid.cell_stride * grid.column_count) == spec.height
    assert len(topics["/augmap/map"]) >= 2  # the map as it grows, not only at the end
    scans = topics["/scan"]
    assert len(scans) >= 10 and all(len(s.ranges) == len(scans[0][1].ranges) for _, s in scans)
    t_end = (res.mapping.sim_time + res.patrol.sim_time) * 1e9
    times = [t for _, msgs in topics.items() for t, _ in msgs]
    assert min(times) >= 0 and max(times) <= t_end + 1e9  # simulated time, not wall time
    ids = {e.id for _, sc in topics["/augmap/scene"] for e in sc.entities}
    assert any(i.startswith("plan/") for i in ids), sorted(ids)[:20]  # the robot's plan
    assert any(i.startswith("object/") for i in ids), sorted(ids)[:20]
    assert "/augmap/metrics" in topics and "/tf" in topics
    # the robot moves on /robot/pose through both phases, not only when the session is told
    poses = topics["/robot/pose"]
    assert len(poses) >= len(scans) // 3  # scans at 5 Hz, poses with each 0.5 s flush
    xs = {round(p.pose.position.x, 2) for _, p in poses}
    assert len(xs) > 5
