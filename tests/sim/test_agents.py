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
