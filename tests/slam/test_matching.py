"""Matchers: offsets recovered on real and synthetic scans; BnB equals exhaustive search."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.slam.logs import read_carmen
from augmap.slam.mapper import Mapper
from augmap.slam.matching import (
    angular_step,
    branch_and_bound,
    correlative_match,
    precompute_grids,
    refine_pose,
    score_pose,
)
from augmap.slam.submaps import Submap
from tests.slam.synthetic import loop_path, make_scans


def _submap_of(scans: list, mapper: Mapper | None = None) -> tuple[Submap, np.ndarray]:
    m = mapper or Mapper()
    sm = Submap(0, Pose2(), 0.05)
    pts0 = None
    for k, s in enumerate(scans):
        pts, frees = m._points(s)
        if pts0 is None:
            pts0 = pts
        sm.insert(Pose2(), pts, frees, (0.0, 0.0), k + 1)
    assert pts0 is not None
    return sm, pts0


def test_recovers_known_offset_of_real_scan(dataset: Callable[..., Path]) -> None:
    """A real Intel scan against a submap of itself (the robot stands still at the start)."""
    log = read_carmen(dataset("slam", "intel", "intel.clf.bz2"))
    sm, pts = _submap_of(log[:20])
    truth = (0.0, 0.0, 0.0)
    for off in [(0.07, -0.04, math.radians(3.0)), (-0.09, 0.06, math.radians(-4.0))]:
        init = (truth[0] + off[0], truth[1] + off[1], truth[2] + off[2])
        c = correlative_match(
            sm.grid,
            sm.origin,
            sm.resolution,
            pts,
            init,
            0.15,
            math.radians(8.0),
            translation_cost=0.0,
            rotation_cost=0.0,
        )
        r = refine_pose(
            sm.grid,
            sm.origin,
            sm.resolution,
            pts,
            (c.x, c.y, c.yaw),
            translation_weight=0.0,
            rotation_weight=0.0,
        )
        assert math.hypot(r.x - truth[0], r.y - truth[1]) < 0.01
        assert abs(math.degrees(r.yaw - truth[2])) < 0.5
        assert r.score > score_pose(sm.grid, sm.origin, 0.05, pts, init) + 0.1


def test_refinement_subcell_on_synthetic_scan() -> None:
    truth = loop_path()[:1]
    scans = make_scans(truth * 10, range_noise=0.0)
    sm, pts = _submap_of(scans)
    rng = np.random.default_rng(1)
    for _ in range(5):
        off = (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(-0.01, 0.01))
        r = refine_pose(
            sm.grid, sm.origin, 0.05, pts, off, translation_weight=0.0, rotation_weight=0.0
        )
        assert math.hypot(r.x, r.y) < 0.01 and abs(math.degrees(r.yaw)) < 0.3


def test_priors_hold_the_pose() -> None:
    truth = loop_path()[:1]
    sm, pts = _submap_of(make_scans(truth * 5, range_noise=0.0))
    init = (0.03, -0.02, 0.0)
    free = refine_pose(
        sm.grid, sm.origin, 0.05, pts, init, translation_weight=0.0, rotation_weight=0.0
    )
    held = refine_pose(
        sm.grid, sm.origin, 0.05, pts, init, translation_weight=1e4, rotation_weight=1e4
    )
    assert math.hypot(free.x, free.y) < 0.01
    assert math.hypot(held.x - init[0], held.y - init[1]) < 0.002


def _exhaustive(
    pre, pts: np.ndarray, init: tuple[float, float, float], wx: int, n_ang: int, step: float
) -> tuple[float, float, float, float]:
    lvl = pre.stack[0]
    best = (-1.0, 0.0, 0.0, 0.0)
    for a in range(-n_ang, n_ang + 1):
        th = init[2] + a * step
        c, s = math.cos(th), math.sin(th)
        gx = np.floor((c * pts[:, 0] - s * pts[:, 1] + init[0] - pre.origin[0]) / pre.resolution)
        gy = np.floor((s * pts[:, 0] + c * pts[:, 1] + init[1] - pre.origin[1]) / pre.resolution)
        for dy in range(-wx, wx + 1):
            for dx in range(-wx, wx + 1):
                u = gx.astype(int) + dx + pre.pad
                v = gy.astype(int) + dy + pre.pad
                inside = (u >= 0) & (u < lvl.shape[1]) & (v >= 0) & (v < lvl.shape[0])
                vals = np.full(len(pts), lvl[0, 0], dtype=float)
                vals[inside] = lvl[v[inside], u[inside]]
                sc = vals.mean() / 255.0
                if sc > best[0]:
                    best = (sc, dx, dy, a)
    return best


def test_branch_and_bound_is_exact() -> None:
    truth = loop_path()[:1]
    sm, pts = _submap_of(make_scans(truth * 5, range_noise=0.0))
    sm.finish(depth=4)
    pre = sm.precomputed
    assert pre is not None
    pts = pts[::6]
    step = angular_step(pts, 0.05)
    init = (0.23, -0.16, math.radians(2.5))
    wx, n_ang = 8, 4
    sc, dx, dy, a = _exhaustive(pre, pts, init, wx, n_ang, step)
    m = branch_and_bound(pre, pts, init, wx * 0.05, n_ang * step, min_score=0.0, angle_step=step)
    assert m is not None
    assert m.score == pytest.approx(sc, abs=1e-9)
    assert m.x == pytest.approx(init[0] + dx * 0.05, abs=1e-9)
    assert m.y == pytest.approx(init[1] + dy * 0.05, abs=1e-9)
    assert m.yaw == pytest.approx(init[2] + a * step, abs=1e-9)
    assert (
        branch_and_bound(
            pre, pts, init, wx * 0.05, n_ang * step, min_score=sc + 1e-3, angle_step=step
        )
        is None
    )


def test_branch_and_bound_finds_far_offset() -> None:
    truth = loop_path()[:1]
    sm, pts = _submap_of(make_scans(truth * 5, range_noise=0.0))
    sm.finish()
    assert sm.precomputed is not None
    m = branch_and_bound(
        sm.precomputed, pts, (1.4, -1.1, math.radians(12.0)), 2.0, math.radians(20.0), 0.5
    )
    assert m is not None
    assert math.hypot(m.x, m.y) < 0.06 and abs(math.degrees(m.yaw)) < 0.5


def test_precomputed_levels_are_box_maxima() -> None:
    rng = np.random.default_rng(0)
    g = rng.uniform(0.0, 0.9, (13, 17)).astype(np.float32)
    g[g < 0.2] = 0.0  # unknown cells
    pre = precompute_grids(g, (0.0, 0.0), 0.05, depth=3, p_min=0.1)
    q = np.ceil(np.maximum(g, 0.1) * 255.0 - 1e-6)
    P = pre.pad
    for h in range(3):
        s = 1 << h
        for y in range(-P, 13):
            for x in range(-P, 17):
                ys, xs = max(y, 0), max(x, 0)
                box = q[ys : max(ys, y + s), xs : max(xs, x + s)]
                want = box.max() if box.size else math.ceil(0.1 * 255)
                if y + s > 13 or x + s > 17 or y < 0 or x < 0:
                    want = max(want, math.ceil(0.1 * 255))
                assert pre.stack[h, y + P, x + P] == want


def test_yaw_margin_keeps_the_predicted_heading_only_when_ambiguous(
    dataset: Callable[..., Path],
) -> None:
    """A clear match moves the heading even with a margin; an all-ambiguous margin keeps it."""
    log = read_carmen(dataset("slam", "intel", "intel.clf.bz2"))
    sm, pts = _submap_of(log[:20])
    init = (0.0, 0.0, math.radians(3.0))
    args = (sm.grid, sm.origin, sm.resolution, pts, init, 0.1, math.radians(8.0))
    clear = correlative_match(*args, translation_cost=0.0, rotation_cost=0.0, yaw_margin=0.03)
    assert abs(math.degrees(clear.yaw)) < 0.5
    held = correlative_match(*args, translation_cost=0.0, rotation_cost=0.0, yaw_margin=10.0)
    assert held.yaw == pytest.approx(init[2], abs=1e-12)
    r = refine_pose(sm.grid, sm.origin, sm.resolution, pts, (clear.x, clear.y, clear.yaw))
    assert r.info is not None
    xx, _, _, yy, _, tt = r.info
    assert xx > 0 and yy > 0 and tt > 0
