"""Synthetic logs that stress what real logs differ in: laser geometry and no-return convention,
biased and noisy odometry, odometry that loses its sign, a corridor of identical doors, glass,
people walking through the scan. Each asserts an error bound and that no false loop closure is
kept (a closure is false when it puts the scan more than 0.25 m / 2.5 deg from its true pose in
the submap it matched)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.slam.config import SlamConfig
from augmap.slam.mapper import Mapper
from tests.slam.synthetic import (
    box,
    closure_errors,
    corridor_path,
    corridor_world,
    drive,
    loop_path,
    loop_world,
    pose_errors,
)

FALSE_XY = 0.25
FALSE_YAW = math.radians(2.5)
BIAS = 0.02  # odometry heading bias (rad/m) of most cases: 1.1 deg/m, which is not trusted


def _run(scans: list, config: SlamConfig | None = None) -> Mapper:  # type: ignore[type-arg]
    m = Mapper(config or SlamConfig())
    for s in scans:
        m.add_scan(s)
    m.finish()
    return m


def _false_closures(m: Mapper, truth: list[Pose2]) -> int:
    return sum(1 for t, y in closure_errors(m, truth) if t > FALSE_XY or y > FALSE_YAW)


@pytest.mark.parametrize(
    ("beams", "fov", "max_range", "no_return"),
    [
        (180, 180.0, 30.0, math.inf),  # Intel / ACES-like, no-return as inf (a ROS driver)
        (181, 180.0, 30.0, 81.91),  # end-to-end 1 deg, the SICK sentinel of FR079 / CSAIL
        (360, 180.0, 50.0, 50.0),  # 0.5 deg, no-returns written as the max range (ACES)
        (361, 180.0, 80.0, 81.83),  # 0.5 deg end to end, Intel's sentinel
        (541, 270.0, 30.0, math.inf),  # a 270 deg laser at 0.5 deg
    ],
)
def test_laser_geometries(beams: int, fov: float, max_range: float, no_return: float) -> None:
    """Beam count, field of view, max range and no-return convention do not change the result:
    the loop closes, no closure is false, the pose error stays small."""
    truth = loop_path(laps=1.1)
    scans = drive(
        loop_world(),
        truth,
        seed=2,
        n_beams=beams,
        fov_deg=fov,
        max_range=max_range,
        no_return=no_return,
        odom_yaw_bias=BIAS,
    )
    m = _run(scans)
    e = pose_errors(m, truth)
    info = (m.loop_closures, _false_closures(m, truth), e.mean(), e.max(), e[-1])
    assert m.loop_closures >= 2, info
    assert _false_closures(m, truth) == 0, info
    # odometry alone ends about 2 m off; measured max 0.45 m (180 beams), under 0.3 m for the rest
    assert e.max() < 0.6 and e[-1] < 0.3, info


def test_corridor_of_identical_doors() -> None:
    """A 30 m corridor with a door every 2 m, driven down and back: along the corridor every
    door looks like the next. No closure may register a door onto another one."""
    truth = corridor_path()
    m = _run(drive(corridor_world(), truth, seed=1, odom_yaw_bias=BIAS))
    e = pose_errors(m, truth)
    info = (m.loop_closures, _false_closures(m, truth), e.mean(), e.max(), e[-1])
    assert _false_closures(m, truth) == 0, info
    assert m.loop_closures >= 5, info  # the way back does revisit the corridor
    # measured: mean 0.25, max 0.52 m (sliding along the corridor between the end rooms)
    assert e.max() < 1.0 and e[-1] < 0.2, (e.mean(), e.max(), e[-1])


def test_corridor_with_biased_noisy_odometry() -> None:
    truth = corridor_path()
    scans = drive(corridor_world(), truth, seed=1, odom_yaw_bias=0.03, odom_noise=(0.01, 0.005))
    m = _run(scans)
    assert _false_closures(m, truth) == 0
    e = pose_errors(m, truth)
    # measured: mean 0.44, max 0.88 m; odometry alone ends 10 m off
    assert e.max() < 1.5, (e.mean(), e.max())


def test_glass_and_people() -> None:
    """Glass walls return nothing; four people walk through the scans. The map still closes."""
    truth = loop_path(laps=1.1)
    glass = np.array([[4, 16, 10, 16], [2.5, 5, 2.5, 11], [21.5, 4, 21.5, 10]], dtype=float)
    people = [
        ((5.0, 1.0), (5.0, 2.0)),
        ((12.0, 0.6), (12.0, 2.2)),
        ((23.0, 6.0), (22.2, 9.0)),
        ((10.0, 14.0), (14.0, 15.0)),
    ]
    scans = drive(loop_world(), truth, seed=3, glass=glass, people=people, odom_yaw_bias=BIAS)
    assert any(np.isinf(s.ranges).any() for s in scans)  # glass gave no-returns
    m = _run(scans)
    e = pose_errors(m, truth)
    info = (m.loop_closures, _false_closures(m, truth), e.mean(), e.max(), e[-1])
    assert m.loop_closures >= 2 and _false_closures(m, truth) == 0, info
    # measured: mean 0.03, max 0.06 m
    assert e.max() < 0.2, (e.mean(), e.max())


def test_biased_noisy_scaled_odometry() -> None:
    """Heading bias 2.9 deg/m, 0.3 deg heading noise per step, 3% distance scale error.

    The outcome depends on the noise realisation: on other seeds and noise levels the mean error
    was 0.12-0.55 m (docs/slam-notes.md); this one is a regression guard, not a margin."""
    truth = loop_path(laps=1.1)
    scans = drive(
        loop_world(), truth, seed=4, odom_yaw_bias=0.05, odom_noise=(0.01, 0.005), odom_scale=0.03
    )
    odo = scans[-1].odom
    assert odo is not None
    assert (truth[0] @ scans[0].odom.inverse() @ odo).between(truth[-1]).translation_norm() > 5
    m = _run(scans)
    assert _false_closures(m, truth) == 0
    e = pose_errors(m, truth)
    # measured: mean 0.29, max 0.81 m since odometry steps are tested only after the first 50
    # moving scans (mean 0.12, max 0.26 m when the first steps could be rejected too)
    assert e.max() < 1.0, (e.mean(), e.max())


def test_odometry_that_loses_its_sign_when_reversing() -> None:
    """The robot backs up 3 m in a room while its odometry says it drives forward (FR079's
    odometry integrates |v| when reversing): the scans reject those steps and the pose follows
    them, not the odometry."""
    segs = np.array(
        box(0, 0, 12, 7)
        + box(3, 5.5, 4, 6.5)
        + box(8, 0.5, 8.6, 1.4)
        + box(10.5, 4.5, 11.2, 6.0)
        + [(5, 0, 5, 1.2), (6.5, 7, 6.5, 5.8)],
        dtype=float,
    )
    out = [Pose2(1.0 + 0.05 * k, 3.0, 0.0) for k in range(120)]  # forward 6 m
    x1 = out[-1].x
    out += [Pose2(x1 - 0.05 * k, 3.0, 0.0) for k in range(1, 60)]  # back 3 m, facing +x
    out += [Pose2(x1 - 2.95 + 0.05 * k, 3.0, 0.0) for k in range(1, 50)]
    scans = drive(segs, out, seed=5, odom_yaw_bias=BIAS)
    odo = scans[0].odom
    assert odo is not None
    fixed = [scans[0]]
    for i in range(1, len(scans)):
        prev, cur = scans[i - 1].odom, scans[i].odom
        assert prev is not None and cur is not None
        d = prev.between(cur)
        if 120 <= i < 179:
            d = Pose2(-d.x, d.y, d.yaw)  # |v|: the sign of the motion is lost
        odo = odo @ d
        fixed.append(replace(scans[i], odom=odo))
    m = _run(fixed, SlamConfig().replace(loop_enabled=False))
    e = pose_errors(m, out)
    assert m.stats()["scans_odometry_rejected"] >= 50
    # measured: 59 of 59 reversing steps rejected, max error 0.09 m (odometry ends 5.9 m off)
    assert e.max() < 0.2, (e.mean(), e.max())


@pytest.mark.xfail(
    strict=True,
    reason="the odometry trust test's thresholds (0.46 deg RMS, bias share 0.2) trust this "
    "unbiased but noisy odometry (0.17 deg per 0.1 m step), and the trusted heading drifts; "
    "the scan-led heading alone ends 0.04 m off (docs/slam-notes.md)",
)
def test_unbiased_noisy_odometry_is_not_over_trusted() -> None:
    truth = loop_path(laps=1.1)
    m = _run(drive(loop_world(), truth, seed=2))
    e = pose_errors(m, truth)
    assert e.max() < 0.3, (e.mean(), e.max())


def test_corridor_of_identical_doors_with_pairwise_consistency() -> None:
    """The same corridor with loop.pairwise on: a match enters the graph only with the support
    of a second, consistent one; still no false closure and the way back still closes."""
    truth = corridor_path()
    m = _run(
        drive(corridor_world(), truth, seed=1, odom_yaw_bias=BIAS),
        SlamConfig().replace(loop_pairwise=True),
    )
    e = pose_errors(m, truth)
    info = (m.loop_closures, _false_closures(m, truth), m.counts["loop_unconfirmed"], e.max())
    assert _false_closures(m, truth) == 0, info
    assert m.loop_closures >= 5, info
    assert e.max() < 1.0 and e[-1] < 0.2, info
