"""The collision monitor: raw points stop or slow the commanded motion, turning stays free."""

from __future__ import annotations

import math

import pytest

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.nav.safety import CollisionMonitor, MonitorConfig


def test_a_point_ahead_stops_or_slows_a_point_beside_does_not() -> None:
    mon = CollisionMonitor(0.2)
    pose = Pose2(0.0, 0.0, 0.0)
    # 0.35 m ahead at 0.45 m/s: contact in about 0.3 s -> stop
    r = mon.check(pose, 0.45, 0.0, [[0.45, 0.0]])
    assert r.scale == 0.0 and r.time_to_collision <= 0.5
    # 0.7 m ahead: contact in about 1.05 s -> slowed, not stopped
    r = mon.check(pose, 0.45, 0.0, [[0.7, 0.0]])
    assert 0.0 < r.scale < 1.0
    # beside the path (0.3 m to the left of the centre line): free
    r = mon.check(pose, 0.45, 0.0, [[0.5, 0.3], [1.0, 0.3]])
    assert r.scale == 1.0 and math.isinf(r.time_to_collision)
    # reversing away from the point ahead: free
    assert mon.check(pose, -0.2, 0.0, [[0.45, 0.0]]).scale == 1.0


def test_turning_on_the_spot_is_always_allowed_and_touching_allows_only_leaving() -> None:
    mon = CollisionMonitor(0.2)
    pose = Pose2(1.0, 1.0, 0.0)
    near = [[1.21, 1.0]]  # inside the margin, ahead
    vl, vr, res = mon.limit(pose, -0.5, 0.5, 0.35, near)  # turning on the spot
    assert (vl, vr) == (-0.5, 0.5) and res.scale == 1.0
    vl, vr, res = mon.limit(pose, 0.3, 0.3, 0.35, near)  # into it
    assert vl == vr == 0.0
    vl, vr, res = mon.limit(pose, -0.3, -0.3, 0.35, near)  # away from it
    assert (vl, vr) == (-0.3, -0.3)
    # a curve that swings into a point on its side is caught
    r = mon.check(Pose2(0, 0, 0), 0.4, 1.2, [[0.25, 0.3]])
    assert r.scale < 1.0


def test_bad_config() -> None:
    with pytest.raises(InputError):
        MonitorConfig(stop_time=2.0, slow_time=1.0)
    with pytest.raises(InputError):
        CollisionMonitor(0.0)
