"""Agents: exact differential-drive kinematics, drifting odometry, path following, the wearer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.sim.agents import (
    DiffDriveParams,
    DiffDriveRobot,
    PathFollower,
    Polyline,
    Wearer,
    integrate_arc,
    wheel_speeds,
)
from augmap.sim.world import WearerSetup


def test_equal_wheels_drive_straight_and_opposite_wheels_turn_in_place() -> None:
    p = integrate_arc(Pose2(1, 2, math.pi / 2), 0.5, 0.5, 0.35)
    assert (p.x, p.y, p.yaw) == pytest.approx((1.0, 2.5, math.pi / 2))
    q = integrate_arc(Pose2(), -0.35 * math.pi / 4, 0.35 * math.pi / 4, 0.35)
    assert (q.x, q.y, q.yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-12)


def test_a_constant_turn_draws_a_circle() -> None:
    params = DiffDriveParams(max_wheel_accel=1e9)
    robot = DiffDriveRobot(Pose2(), params)
    v, w = 0.4, 0.5  # radius 0.8 m
    vl, vr = wheel_speeds(v, w, params.wheel_base)
    steps = 400
    dt = 2 * math.pi / w / steps
    for _ in range(steps):
        robot.step(vl, vr, dt)
    assert math.hypot(robot.pose.x, robot.pose.y) < 1e-9
    assert robot.distance == pytest.approx(2 * math.pi * 0.8)


def test_odometry_drifts_but_truth_does_not() -> None:
    robot = DiffDriveRobot(Pose2(), DiffDriveParams(), rng=np.random.default_rng(3))
    for _ in range(300):
        robot.step(0.5, 0.5, 0.1)
    assert robot.pose.y == pytest.approx(0.0, abs=1e-9)
    assert robot.pose.x == pytest.approx(15.0, abs=0.2)  # less the acceleration ramp
    assert abs(robot.odom.y) > 0.05  # scale errors bend the odometry's path


def test_wheel_limits() -> None:
    robot = DiffDriveRobot(Pose2(), DiffDriveParams(max_wheel_speed=0.5, max_wheel_accel=1.0))
    robot.step(5.0, 5.0, 0.1)
    assert robot.v_left == pytest.approx(0.1)
    for _ in range(20):
        robot.step(5.0, 5.0, 0.1)
    assert robot.v_right == pytest.approx(0.5)


def test_path_follower_reaches_the_goal() -> None:
    path = Polyline([[0, 0], [2, 0], [2, 2]])
    assert path.length == pytest.approx(4.0)
    follower = PathFollower(path)
    robot = DiffDriveRobot(Pose2(0, 0, math.pi), DiffDriveParams())
    max_dev = 0.0
    for _ in range(400):
        if follower.done(robot.pose):
            break
        robot.step(*follower.command(robot.pose), 0.05)
        p = robot.pose
        dev = min(abs(p.y) if p.x <= 2 else math.inf, abs(p.x - 2) if p.y >= 0 else math.inf)
        max_dev = max(max_dev, dev)
    assert follower.done(robot.pose)
    assert max_dev < 0.3


def test_wearer_walks_its_path_and_looks_around() -> None:
    w = Wearer(WearerSetup(((0.0, 0.0), (4.0, 0.0)), speed=1.0, start=1.0))
    x, y, _, _ = w.state(3.0)
    assert (x, y) == pytest.approx((2.0, 0.0))
    yaws = [w.state(t)[2] for t in np.linspace(1, 5, 50)]
    assert max(yaws) > math.radians(45) and min(yaws) < -math.radians(45)
    pitches = [w.state(t)[3] for t in np.linspace(1, 11, 100)]
    assert max(pitches) > math.radians(25)
    head = w.head_pose(3.0)
    assert head[2, 3] == pytest.approx(1.6)
    assert w.finished(5.1) and not w.finished(4.9)


# -- people and vehicles ---------------------------------------------------------------------

ROOM = """\
format: 1
name: hall
room: {{size: [10.0, 6.0]}}
{extra}
"""


def _hall(tmp_path: object, extra: str = "") -> object:
    from pathlib import Path

    from augmap.sim.world import load_world

    p = Path(str(tmp_path)) / "hall.yaml"
    p.write_text(ROOM.format(extra=extra))
    return load_world(p)


def _run(
    walkers: object, robot: tuple[float, float], r_robot: float, seconds: float
) -> list[list[tuple[float, float, float, float] | None]]:
    out = []
    for _ in range(round(seconds / 0.1)):
        walkers.step(0.1, robot, r_robot)  # type: ignore[attr-defined]
        out.append(walkers.states())  # type: ignore[attr-defined]
    return out


def test_a_person_steps_around_a_standing_robot(tmp_path: object) -> None:
    from augmap.sim.agents import ClearanceField, Pedestrians
    from augmap.sim.world import Person

    w = _hall(tmp_path)
    p = Person("p", ((1.0, 3.0), (9.0, 3.0)), speed=1.2, mode="once", radius=0.25)
    walkers = Pedestrians([p], field=ClearanceField(w))  # type: ignore[arg-type]
    robot = (5.0, 3.0)
    states = _run(walkers, robot, 0.2, 10.0)
    xy = np.array([s[0][:2] for s in states if s[0] is not None])
    d = np.hypot(xy[:, 0] - robot[0], xy[:, 1] - robot[1])
    assert d.min() >= 0.25 + 0.2  # never through the robot
    assert d.min() < 1.2  # ... but past it, not far around
    assert xy[:, 0].max() > 8.0  # and on to the end, without waiting
    assert np.abs(xy[:, 1] - 3.0).max() > 0.3  # by stepping aside


def test_a_person_enters_only_where_there_is_room(tmp_path: object) -> None:
    from augmap.sim.agents import ClearanceField, Pedestrians
    from augmap.sim.world import Person

    w = _hall(tmp_path)
    p = Person("p", ((3.0, 3.0), (9.0, 3.0)), speed=1.2, start=0.5, mode="once", radius=0.25)
    walkers = Pedestrians([p], field=ClearanceField(w))  # type: ignore[arg-type]
    # the robot stands on the person's start point: they wait to come in
    states = _run(walkers, (3.1, 3.0), 0.2, 3.0)
    assert all(s[0] is None for s in states)
    # once it has moved off, they enter and walk
    states = _run(walkers, (3.0, 1.0), 0.2, 2.0)
    xy = np.array([s[0][:2] for s in states if s[0] is not None])
    assert len(xy) > 10 and xy[:, 0].max() > 4.0


def test_a_person_never_walks_through_a_robot_in_a_doorway_and_turns_back(
    tmp_path: object,
) -> None:
    from augmap.sim.agents import ClearanceField, CrowdConfig, Pedestrians
    from augmap.sim.world import Person

    w = _hall(
        tmp_path,
        "walls:\n  - {from: [5, 0], to: [5, 6]}\nroom_doors: []\n".replace("room_doors: []\n", ""),
    )
    from dataclasses import replace

    from augmap.sim.world import Door

    w = replace(w, doors=(Door("point", 0.0, 0.9, 2.1, (5.0, 3.0)),))  # type: ignore[type-var]
    p = Person("p", ((1.0, 3.0), (9.0, 3.0)), speed=1.2, mode="pingpong", radius=0.25)
    cfg = CrowdConfig()
    walkers = Pedestrians([p], field=ClearanceField(w), config=cfg)  # type: ignore[arg-type]
    robot = (5.0, 3.0)  # standing in the 0.9 m doorway
    states = _run(walkers, robot, 0.2, 20.0)
    xy = np.array([s[0][:2] for s in states])
    d = np.hypot(xy[:, 0] - robot[0], xy[:, 1] - robot[1])
    assert d.min() >= 0.45 - 1e-6  # never through the robot
    assert xy[:, 0].max() < 5.0  # nor through the wall
    # they wait a while, then give up and walk back (nobody waits forever)
    assert xy[100:, 0].min() < xy[:, 0].max() - 1.5


def test_people_crossing_keep_apart(tmp_path: object) -> None:
    from augmap.sim.agents import ClearanceField, Pedestrians
    from augmap.sim.world import Person

    w = _hall(tmp_path)
    a = Person("a", ((1.0, 3.0), (9.0, 3.0)), speed=1.2, mode="once", radius=0.24)
    b = Person("b", ((5.0, 0.4), (5.0, 5.6)), speed=1.0, mode="once", radius=0.24, start=1.33)
    walkers = Pedestrians([a, b], field=ClearanceField(w))  # type: ignore[arg-type]
    states = _run(walkers, (-5.0, -5.0), 0.2, 9.0)
    gaps = [
        math.hypot(s[0][0] - s[1][0], s[0][1] - s[1][1])
        for s in states
        if s[0] is not None and s[1] is not None
    ]
    assert min(gaps) >= 0.48 - 1e-6


def test_a_vehicle_brakes_for_a_robot_in_its_lane_then_backs_off(tmp_path: object) -> None:
    from augmap.sim.agents import ClearanceField, Pedestrians
    from augmap.sim.world import Vehicle

    w = _hall(tmp_path)
    v = Vehicle.make("fork", ((1.5, 3.0), (9.0, 3.0)), (2.2, 1.0, 2.0), speed=1.5)
    walkers = Pedestrians([v], field=ClearanceField(w))  # type: ignore[arg-type]
    robot = (6.5, 3.0)
    gaps = []
    xs = []
    for _ in range(250):
        walkers.step(0.1, robot, 0.2)
        body = walkers.bodies()[0]
        assert body is not None
        c, r = body
        gaps.append(float(np.min(np.hypot(c[:, 0] - robot[0], c[:, 1] - robot[1]))) - r - 0.2)
        xs.append(walkers.states()[0][0])  # type: ignore[index]
    assert min(gaps) > 0.2  # stopped short of the robot
    assert min(xs[150:]) < max(xs) - 1.0  # and, blocked for long, drove back


def test_the_anticipatory_force() -> None:
    from augmap.sim.agents import ttc_force

    # moving apart: nothing
    f, tau = ttc_force(np.array([1.0, 0.0]), np.array([1.0, 0.0]), 0.5, 1.5, 3.0)
    assert tau == math.inf and not f.any()
    # head-on with a small offset: pushed back and to the offset's side, seconds ahead
    f, tau = ttc_force(np.array([-3.0, 0.1]), np.array([1.2, 0.0]), 0.5, 1.5, 3.0)
    assert 1.0 < tau < 3.0 and f[0] < 0 and f[1] > 0
    # the nearer the collision, the stronger
    g, _ = ttc_force(np.array([-1.5, 0.1]), np.array([1.2, 0.0]), 0.5, 1.5, 3.0)
    assert np.hypot(*g) > np.hypot(*f)
    # overlapping: straight apart
    f, tau = ttc_force(np.array([0.2, 0.0]), np.array([0.0, 0.0]), 0.5, 1.5, 3.0)
    assert tau == 0.0 and f[0] > 0 and f[1] == 0
