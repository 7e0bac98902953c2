"""Submap insertion, the mapper on a synthetic loop (with and without odometry), real Intel."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.slam.config import SlamConfig
from augmap.slam.evaluate import evaluate_relations, read_relations
from augmap.slam.logs import read_carmen
from augmap.slam.mapper import Mapper, voxel_filter
from augmap.slam.submaps import Submap
from tests.slam.synthetic import loop_path, make_scans


def test_submap_insert_hit_miss_once_per_scan() -> None:
    sm = Submap(0, Pose2(), 0.1, initial_extent=1.0)
    hits = np.array([[2.05, 0.05], [2.06, 0.04]])  # same cell twice: one update
    n = sm.insert(Pose2(), hits, np.zeros((0, 2)), (0.0, 0.0), 1)
    cell = sm.grid[int((0.05 - sm.origin[1]) / 0.1), int((2.05 - sm.origin[0]) / 0.1)]
    assert cell == pytest.approx(0.55)
    free = sm.grid[int((0.05 - sm.origin[1]) / 0.1), int((1.05 - sm.origin[0]) / 0.1)]
    assert free == pytest.approx(0.49)
    assert n == 21  # 20 free cells from x=0 to 2 and one hit
    # the grid grew to hold the beam, the origin stays in place
    assert sm.bbox()[2] > 2.05
    sm.insert(Pose2(), hits, np.zeros((0, 2)), (0.0, 0.0), 2)
    cell2 = sm.grid[int((0.05 - sm.origin[1]) / 0.1), int((2.05 - sm.origin[0]) / 0.1)]
    odds = 0.55 / 0.45
    assert cell2 == pytest.approx(odds * odds / (1 + odds * odds), rel=1e-5)


def test_no_return_rays_clear_but_never_mark() -> None:
    sm = Submap(0, Pose2(), 0.1)
    sm.insert(Pose2(), np.zeros((0, 2)), np.array([[3.0, 0.05]]), (0.0, 0.0), 1)
    assert sm.grid.max() == pytest.approx(0.49)
    assert (sm.grid > 0).sum() == 31


def test_voxel_filter_keeps_one_per_voxel() -> None:
    p = np.array([[0.0, 0.0], [0.01, 0.01], [0.31, 0.0], [0.32, 0.001]])
    out = voxel_filter(p, 0.025)
    assert len(out) == 2 and np.allclose(out[0], [0.0, 0.0])


def _run(scans: list, config: SlamConfig) -> Mapper:
    m = Mapper(config)
    for s in scans:
        m.add_scan(s)
    m.finish()
    return m


def _errors(m: Mapper, truth: list[Pose2]) -> np.ndarray:
    ps = m.poses
    g = truth[0] @ ps[0].inverse()
    return np.array([(g @ p).between(t).translation_norm() for p, t in zip(ps, truth, strict=True)])


def test_loop_closure_on_synthetic_loop() -> None:
    truth = loop_path()
    scans = make_scans(truth, seed=0)
    odo = scans[-1].odom
    assert odo is not None
    odom_err = (truth[0] @ scans[0].odom.inverse() @ odo).between(truth[-1]).translation_norm()
    assert odom_err > 3.0  # the odometry alone is far off at the end of the loop
    cfg = SlamConfig()
    local = _run(scans, cfg.replace(loop_enabled=False))
    full = _run(scans, cfg)
    e_local, e_full = _errors(local, truth), _errors(full, truth)
    assert full.loop_closures >= 5 and local.loop_closures == 0
    assert full.graph.count("loop") == full.loop_closures
    # measured: mean 0.060 -> 0.039 m, end 0.105 -> 0.053 m (the closure pulls the end back)
    assert e_full.mean() < 0.8 * e_local.mean()
    assert e_full[-1] < 0.7 * e_local[-1]
    assert e_full[-1] < 0.08 and e_full.max() < 0.15
    assert len(full.poses) == len(scans)
    # every scan gets a pose, inserted or not
    stats = full.stats()
    assert stats["scans"] == len(scans) and 0 < stats["inserted"] < len(scans)


@pytest.mark.parametrize(
    ("odometry", "trusted"),
    [
        ({"odom_drift": 0.0, "odom_noise": (0.005, 0.001)}, True),  # unbiased, 0.06 deg/step
        ({"odom_drift": 0.02}, False),  # a steady heading bias of 1.1 deg/m
        ({"odom_drift": 0.0, "odom_noise": (0.005, 0.02)}, False),  # 1.1 deg heading noise/step
    ],
)
def test_odometry_heading_is_trusted_only_when_it_proves_accurate(
    odometry: dict, trusted: bool
) -> None:
    scans = make_scans(loop_path(laps=0.4), seed=2, **odometry)
    m = _run(scans, SlamConfig().replace(loop_enabled=False))
    n = m.stats()["scans_heading_from_odometry"]
    # measured: 228 of 280 scans trusted for clean odometry, none for the other two
    if trusted:
        assert m.odom_trusted and n > 0.6 * len(scans)
    else:
        assert not m.odom_trusted and n == 0
    # the explicit modes do not look at the innovations
    fixed = _run(
        scans[:60], SlamConfig().replace(loop_enabled=False, local_rotation_prior="search")
    )
    assert fixed.stats()["scans_heading_from_odometry"] == 0
    pinned = _run(
        scans[:60], SlamConfig().replace(loop_enabled=False, local_rotation_prior="prediction")
    )
    st = pinned.stats()  # every scan after the first, unless the scan rejected its odometry step
    assert st["scans_heading_from_odometry"] == 59 - st["scans_odometry_rejected"] >= 50


@pytest.mark.parametrize(
    ("odometry", "beams", "end_bound", "max_bound"),
    [
        # unbiased, low-noise odometry is trusted
        ({"odom_drift": 0.0, "odom_noise": (0.005, 0.001)}, 180, 0.1, 0.18),
        # a 360-beam (0.5 deg) laser, biased odometry: measured mean 0.075, end 0.038, max 0.152 m
        ({}, 360, 0.08, 0.2),
    ],
)
def test_synthetic_loop_closes_with_trusted_odometry_and_360_beams(
    odometry: dict, beams: int, end_bound: float, max_bound: float
) -> None:
    truth = loop_path()
    scans = make_scans(truth, seed=0, n_beams=beams, **odometry)
    m = _run(scans, SlamConfig())
    e = _errors(m, truth)
    assert m.loop_closures >= 5
    assert e[-1] < end_bound and e.max() < max_bound, (e.mean(), e[-1], e.max())
    assert (m.stats()["scans_heading_from_odometry"] > 0) == (odometry.get("odom_drift") == 0.0)
    assert m.stats()["report"]["loop_closures_accepted"] == m.loop_closures


def test_loop_candidates_by_distance_to_the_submap_trajectory() -> None:
    """A node near the far end of a long submap is a candidate although the submap's origin is
    beyond loop_max_distance; measuring to the origin (Cartographer's way) misses it."""
    scans = make_scans(loop_path(), seed=0)
    cfg = SlamConfig().replace(loop_max_distance=4.0)
    traj = _run(scans, cfg)
    origin = _run(scans, cfg.replace(loop_distance_to="origin"))
    assert traj.counts["loop_searches"] > origin.counts["loop_searches"]
    assert traj.loop_closures >= origin.loop_closures


@pytest.mark.slow
def test_intel_without_odometry(dataset: Callable[..., Path]) -> None:
    """Laser only: constant-velocity prediction and the wider correlative window."""
    log = read_carmen(dataset("slam", "intel", "intel.clf.bz2"))
    rel = read_relations(dataset("slam", "intel", "intel.relations"))
    scans = [dataclasses.replace(s, odom=None) for s in log[:1500]]
    m = _run(scans, SlamConfig())
    traj = m.trajectory()
    keys = {t for t, _ in traj}
    res = evaluate_relations(traj, [r for r in rel if r.t1 in keys and r.t2 in keys])
    # measured 0.030 m / 0.35 deg (with odometry: 0.016-0.027 m)
    assert res["n"] > 100 and res["trans_mean"] < 0.04, res
    assert m.stats()["inserted"] > 300


def test_occupancy_map_of_synthetic_world() -> None:
    truth = loop_path(laps=0.4)
    m = _run(make_scans(truth, seed=1), SlamConfig())
    spec, data = m.occupancy()
    assert data.dtype == np.int8 and data.shape == spec.shape
    assert set(np.unique(data)).issubset(set(range(-1, 101)))
    # the outer wall at y = 0 along the first corridor is occupied, its centre line is free
    g = truth[0] @ m.poses[0].inverse()  # map <- truth alignment is identity at the start
    assert g.translation_norm() < 0.005
    wall = spec.world_to_cell([[x, -0.01] for x in np.arange(3.0, 9.0, 0.5)])
    cen = spec.world_to_cell([[x, 1.25] for x in np.arange(3.0, 9.0, 0.5)])
    near_wall = [data[max(iy - 1, 0) : iy + 2, ix].max() for ix, iy in wall]
    assert np.mean(np.array(near_wall) >= 65) > 0.8
    assert np.all(data[cen[:, 1], cen[:, 0]] == 0) or np.mean(data[cen[:, 1], cen[:, 0]] < 25) > 0.9
    coarse_spec, coarse = m.occupancy(resolution=0.1)
    assert coarse_spec.resolution == 0.1 and coarse.shape[0] < data.shape[0]
    # a given grid on the same lattice is a window of the bounding one: the same cells agree
    ox, oy = 20, 10
    given = GridSpec(0.05, 200, 100, (spec.origin[0] + ox * 0.05, spec.origin[1] + oy * 0.05, 0.0))
    gspec, gdata = m.occupancy(spec=given)
    assert gspec == given and gdata.shape == (100, 200)
    same = data[oy : oy + 100, ox : ox + 200]
    assert np.mean(same == gdata) > 0.999


def test_trajectory_frames_and_timestamps() -> None:
    truth = loop_path(laps=0.1)
    scans = make_scans(truth, seed=3)
    scans = [s.__class__(**{**s.__dict__, "laser_offset": Pose2(0.2, 0.0, 0.0)}) for s in scans]
    m = _run(scans, SlamConfig().replace(loop_enabled=False))
    robot = m.trajectory("robot")
    laser = m.trajectory("laser")
    assert [t for t, _ in robot] == [s.timestamp_text for s in scans]
    for (_, r), (_, la) in zip(robot, laser, strict=True):
        assert (r @ Pose2(0.2, 0.0, 0.0)).between(la).translation_norm() < 1e-9
    with pytest.raises(ValueError, match="frame"):
        m.trajectory("base")


@pytest.mark.slow
def test_intel_first_1500_scans(dataset: Callable[..., Path]) -> None:
    log = read_carmen(dataset("slam", "intel", "intel.clf.bz2"))
    rel = read_relations(dataset("slam", "intel", "intel.relations"))
    scans = log[:1500]
    m = _run(scans, SlamConfig())
    traj = m.trajectory()
    keys = {t for t, _ in traj}
    inside = [r for r in rel if r.t1 in keys and r.t2 in keys]
    assert len(inside) > 100
    res = evaluate_relations(traj, inside)
    assert res["missing"] == 0
    # measured 0.016-0.027 m over this span during development; the bound leaves some margin
    assert res["trans_mean"] < 0.035, res
    assert res["rot_mean"] < 0.5, res
    assert m.loop_closures > 10
    assert math.isfinite(m.graph.last_error or 0.0)
    # Intel's odometry heading drifts ~3 deg/m: it is never trusted
    assert m.stats()["scans_heading_from_odometry"] == 0


@pytest.mark.slow
def test_hospital_first_1500_scans(dataset: Callable[..., Path]) -> None:
    """The hospital's odometry heading is better than scan matching along its corridors: it is
    trusted for most of the span, and the relations inside it stay small."""
    log = read_carmen(dataset("slam", "fr-clinic", "fr-clinic_robotlaser.clf.bz2"))
    rel = read_relations(dataset("slam", "fr-clinic", "fr-clinic.relations"))
    m = _run(log[:1500], SlamConfig())
    traj = m.trajectory()
    keys = {t for t, _ in traj}
    res = evaluate_relations(traj, [r for r in rel if r.t1 in keys and r.t2 in keys])
    assert res["n"] > 500 and res["missing"] == 0
    assert m.stats()["scans_heading_from_odometry"] > 1200  # measured 1343
    # measured 0.057 m / 0.57 deg over this span (0.056 m / 0.81 deg with the search prior)
    assert res["trans_mean"] < 0.075, res
    assert res["rot_mean"] < 0.7, res


def test_a_false_loop_closure_is_removed_and_reported() -> None:
    """A closure that puts a scan 1.5 m from where the rest of the map has it is removed by the
    final residual test and named in one warning; the closures that only differ by the match
    noise (under two cells) raise none."""
    from augmap.slam.posegraph import Constraint

    truth = loop_path()
    scans = make_scans(truth, seed=0)
    m = Mapper(SlamConfig())
    for s in scans:
        m.add_scan(s)
    clean = m.report()
    assert clean["warnings"] == [] and not clean["suspicious_loop_closures"]
    found = m.loop_closures
    assert found >= 5
    # a closure of the last node to the first submap, 1.5 m off along x
    node = m.nodes[-1]
    true_rel = m.graph.submaps[0].between(m.graph.nodes[node.id])
    c = m.config.graph
    sig = (c.loop_sigma_xy, c.loop_sigma_xy, math.radians(c.loop_sigma_yaw))
    bogus = Constraint("loop", ("s", 0), ("x", node.id), true_rel @ Pose2(1.5, 0.0, 0.0), sig)
    m.graph.add(dataclasses.replace(bogus, huber=c.loop_huber))
    m.counts["loop_closures"] += 1
    m.finish()
    rep = m.report()
    index = len(m.graph.constraints) - 1
    assert index in m.graph.removed
    assert m.removed_shift[index] > 1.0
    assert rep["suspicious_loop_closures"] and rep["loop_closures_removed_beyond_2_cells"] >= 1
    assert len(rep["warnings"]) == 1 and "contradicted the rest of the map" in rep["warnings"][0]
    assert (
        f"scans {node.scan_index}" in rep["warnings"][0]
        or str(node.scan_index) in (rep["warnings"][0])
    )
    # the map is not bent by it: the end of the loop stays where the truth has it
    assert _errors(m, truth)[-1] < 0.1
