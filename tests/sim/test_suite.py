"""The suite's plan, its targets and its worst case."""

from __future__ import annotations

import math

import pytest

from augmap.errors import InputError
from augmap.sim.suite import TARGETS, missed, plan_suite, run_figures, worst_case


def _metrics(**kw: float) -> dict[str, object]:
    m: dict[str, object] = {
        "map_iou": {"all": kw.get("all", 0.97), "robot_only": kw.get("robot", 0.9)},
        "object_position_error_m": {"pinhole": {"mean": kw.get("pe", 0.02)}},
        "semantic_completeness": {"multi_view": kw.get("comp", 0.95)},
        "slam_ate_m": 0.05,
        "navigation": {
            "trials": 20,
            "reached_goal": kw.get("reached", 20),
            "collisions": kw.get("collisions", 0),
            "pedestrian_encounters": kw.get("enc", 10),
            "avoided": kw.get("avoided", 10),
        },
        "events": {"precision": 1.0, "recall": 1.0, "false_reports": 0},
        "timing": {"loop_hz": 12.0},
    }
    return m


def test_plan_cycles_the_kinds_and_counts_seeds() -> None:
    runs = plan_suite(5, ["office", "warehouse"], seeds=2)
    assert len(runs) == 10
    assert [(r.kind, r.world_seed) for r in runs[::2]] == [
        ("office", 0),
        ("warehouse", 0),
        ("office", 1),
        ("warehouse", 1),
        ("office", 2),
    ]
    with pytest.raises(InputError, match="castle"):
        plan_suite(3, ["castle"])


def test_targets_are_met_or_named() -> None:
    good = run_figures(_metrics())
    assert missed(good) == []
    bad = run_figures(
        _metrics(collisions=1, reached=18, avoided=9, all=0.94, robot=0.95, comp=0.9, pe=0.05)
    )
    assert set(missed(bad)) == set(TARGETS)
    nan = run_figures(_metrics(pe=math.nan))
    assert missed(nan) == ["position_error_m"]
    # 19 of 20 is 95 %: met
    assert "reached_ratio" not in missed(run_figures(_metrics(reached=19)))


def test_worst_case_names_the_run() -> None:
    rows = []
    for name, kw in (("a", {"all": 0.96}), ("b", {"all": 0.93, "collisions": 2}), ("c", {})):
        fig = run_figures(_metrics(**kw))
        rows.append({"run": name, "kind": "office", **fig, "missed": missed(fig)})
    rows.append({"run": "d", "kind": "office", "error": "boom"})
    w = worst_case(rows)
    assert w["iou_all"] == {"worst": 0.93, "run": "b", "target": 0.95}
    assert w["collisions"]["worst"] == 2 and w["collisions"]["run"] == "b"
    assert w["runs_meeting_all_targets"] == 2 and w["errors"] == 1 and w["runs"] == 4
