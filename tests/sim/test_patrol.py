"""The patrol in generated worlds on the true map: mechanisms that keep the robot safe."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.sim.demo import DemoConfig, run_configs
from augmap.sim.generate import generate
from augmap.sim.patrol import PatrolConfig, run_patrol, truth_mapping, what_was_hit
from augmap.sim.world import Change, World, WorldObject, parse_world


def _leg_world(kind: str, seed: int) -> tuple[World, tuple[float, float], tuple[float, float]]:
    """A generated world without people or scripted changes, and its longest patrol leg."""
    w = parse_world(generate(kind, seed), f"<{kind} {seed}>")
    w = replace(w, people=(), vehicles=(), changes=())
    p = w.robot.patrol
    k = max(range(len(p)), key=lambda i: math.dist(p[i], p[(i + 1) % len(p)]))
    return w, p[k], p[(k + 1) % len(p)]


@pytest.mark.slow
def test_an_empty_pallet_left_below_the_scan_plane_is_driven_around() -> None:
    from augmap.nav.astar import AStarPlanner

    w, a, b = _leg_world("corridor", 1)
    # an empty pallet (0.14 m, under the LiDAR's 0.2 m plane) appears 3.5 m along the robot's way
    # to the next patrol point, across its path, before it sets off
    m0 = truth_mapping(w, run_configs(w, DemoConfig())[0])
    pts = np.asarray(AStarPlanner().plan(m0.session.costmap(), m0.spec, a, b).points)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    assert arc[-1] > 4.5
    k = int(np.searchsorted(arc, 3.5))
    mid = pts[k]
    d = pts[min(k + 3, len(pts) - 1)] - pts[max(k - 3, 0)]
    pallet = WorldObject(
        "pallet_left",
        "pallet",
        "box",
        Pose2(float(mid[0]), float(mid[1]), math.atan2(d[1], d[0]) + math.pi / 2),
        (0.8, 0.6, 0.14),
    )
    d0 = pts[min(4, len(pts) - 1)] - pts[0]
    w = replace(w, changes=(Change(0.0, "add", "pallet_left", obj=pallet),))
    start = Pose2(a[0], a[1], math.atan2(d0[1], d0[0]))
    w = replace(w, robot=replace(w.robot, start=start, patrol=(a, b)))
    results = {}
    for camera in (True, False):
        mcfg, pcfg = run_configs(w, DemoConfig(trials=1))
        pcfg = replace(pcfg, camera_obstacles=camera, collision_monitor=camera)
        m = truth_mapping(w, mcfg, 0)
        res = run_patrol(w, m, m.session, mcfg, pcfg, 0)
        results[camera] = res
    with_camera = results[True]
    assert with_camera.collisions == 0 and with_camera.trials[0].reached
    # without the depth camera in the obstacle layer the LiDAR alone never sees it
    without = results[False]
    assert without.collisions >= 1
    assert without.collision_log[0]["with"] == "pallet_left"
    assert without.collision_log[0]["kind"] == "object"


def test_what_was_hit_names_walls_glass_objects_and_holes(tmp_path: object) -> None:
    from pathlib import Path

    from augmap.sim.world import load_world

    p = Path(str(tmp_path)) / "w.yaml"
    p.write_text(
        "format: 1\nroom: {size: [6, 4]}\n"
        "walls:\n  - {from: [3, 0], to: [3, 2], thickness: 0.02, material: glass}\n"
        "holes:\n  - {outline: [[4, 3], [5, 3], [5, 3.8], [4, 3.8]]}\n"
        "objects:\n  - {id: crate, class: crate, shape: box, pose: [1, 3, 0],"
        " size: [0.5, 0.5, 0.5]}\n"
    )
    w = load_world(p)
    assert what_was_hit(w, 0.0, 0.15, 1.0, 0.2)["kind"] == "wall"
    assert what_was_hit(w, 0.0, 2.85, 1.0, 0.2)["kind"] == "glass"
    assert what_was_hit(w, 0.0, 1.0, 2.6, 0.2) == {
        "kind": "object",
        "id": "crate",
        "class": "crate",
    }
    assert what_was_hit(w, 0.0, 4.5, 2.9, 0.2)["kind"] == "hole"
    assert np.isfinite(PatrolConfig().camera_obstacle_lifetime)
