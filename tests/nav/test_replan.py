"""Dynamic layer and the slow / pause / replan state machine, driven like a patrol loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from PIL import Image

from augmap.errors import InputError, StateError
from augmap.grid.spec import GridSpec
from augmap.nav.astar import NoPathError
from augmap.nav.replan import (
    DynamicLayer,
    PredictedObstacle,
    ReplanConfig,
    Replanner,
    obstacles_from_tracker,
    replan_picture,
    uncertainty_radius,
)
from augmap.nav.tracking import PeopleTracker, TrackerConfig

FloatArray = npt.NDArray[np.float64]


def corridor(
    width_m: float = 10.0, height_m: float = 4.0, res: float = 0.05
) -> tuple[GridSpec, npt.NDArray[np.uint8]]:
    spec = GridSpec(res, round(width_m / res), round(height_m / res))
    cost = np.zeros(spec.shape, np.uint8)
    cost[0, :] = cost[-1, :] = 254
    cost[:, 0] = cost[:, -1] = 254
    return spec, cost


def advance(points: FloatArray, xy: FloatArray, ds: float) -> FloatArray:
    """Move ``ds`` metres along the polyline from the point nearest to ``xy``."""
    seg = np.diff(points, axis=0)
    lens = np.hypot(*seg.T)
    s = np.concatenate([[0.0], np.cumsum(lens)])
    # nearest point on the polyline
    best, best_s = math.inf, 0.0
    for k in range(len(seg)):
        if lens[k] == 0:
            continue
        t = float(np.clip((xy - points[k]) @ seg[k] / lens[k] ** 2, 0, 1))
        d = float(np.hypot(*(points[k] + t * seg[k] - xy)))
        if d < best:
            best, best_s = d, s[k] + t * lens[k]
    target = min(best_s + ds, s[-1])
    k = int(np.clip(np.searchsorted(s, target) - 1, 0, len(seg) - 1))
    t = (target - s[k]) / lens[k] if lens[k] else 0.0
    return points[k] + t * seg[k]


def test_uncertainty_radius() -> None:
    cov = np.array([[[0.04, 0.0], [0.0, 0.01]], [[0.0, 0.0], [0.0, 0.0]]])
    np.testing.assert_allclose(uncertainty_radius(cov, 0.3, 2.0), [0.3 + 2 * 0.2, 0.3])


def test_dynamic_layer_capsules_and_ttl() -> None:
    spec = GridSpec(0.1, 50, 30)
    layer = DynamicLayer(spec)
    ob = PredictedObstacle.discs(1, [[1.0, 1.5], [3.0, 1.5]], [0.5, 0.5], [0.0, 1.0])
    win = layer.mark([ob], now=10.0, ttl=0.5)
    m = layer.blocked(10.2)
    centres = spec.cell_to_world(np.stack(np.nonzero(m.T), axis=1))
    # every blocked cell centre lies within 0.5 m of the segment, and the segment's cells are in
    d = np.abs(centres[:, 1] - 1.5)
    inside_x = (centres[:, 0] >= 1.0) & (centres[:, 0] <= 3.0)
    assert (d[inside_x] <= 0.5 + 1e-9).all()
    assert m[15, 10:31].all()
    assert not m[15, 40]
    assert not win.empty
    assert m[win.slices].sum() == m.sum()
    assert not layer.blocked(10.6).any()  # expired
    cost = np.zeros(spec.shape, np.uint8)
    cost[0, 0] = 255
    out = layer.apply(cost, 10.2)
    assert (out[m] == 254).all()
    assert out[0, 0] == 255
    assert cost.max() == 255 and (cost[m] == 0).all()  # input untouched
    i8 = layer.to_int8(10.2)
    assert set(np.unique(i8)) == {-1, 100}
    layer.grow_to(*spec.grow((-1.0, -1.0, 5.0, 3.0)))
    assert layer.blocked(10.2).sum() == m.sum()


def test_obstacle_validation() -> None:
    with pytest.raises(InputError, match="obstacle 3"):
        PredictedObstacle(3, np.zeros((2, 2)), np.zeros((3, 2, 2)), np.zeros(2))
    with pytest.raises(InputError, match="positive definite"):
        PredictedObstacle.discs(4, [[0.0, 0.0]], [0.0])


def test_gaussian_ellipses_follow_the_covariance() -> None:
    spec = GridSpec(0.05, 120, 120)
    cov = np.array([[[0.09, 0.0], [0.0, 0.01]]])  # sigma 0.3 m along x, 0.1 m along y
    ob = PredictedObstacle.from_gaussian(
        1, [[3.0, 3.0]], cov, [0.0], person_radius=0.2, n_sigma=2.0
    )
    assert ob.radii[0] == pytest.approx(0.2 + 0.6)
    layer = DynamicLayer(spec)
    layer.mark([ob], 0.0, 1.0)
    m = layer.blocked(0.5)
    c = spec.cell_to_world(np.stack(np.nonzero(m.T), axis=1)) - 3.0
    assert np.abs(c[:, 0]).max() == pytest.approx(0.8, abs=0.05)
    assert np.abs(c[:, 1]).max() == pytest.approx(0.4, abs=0.05)
    capped = PredictedObstacle.from_gaussian(1, [[3.0, 3.0]], cov, [0.0], 0.2, 2.0, max_growth=0.1)
    np.testing.assert_allclose(np.sqrt(np.linalg.eigvalsh(capped.shapes[0])), [0.3, 0.3])


def test_fast_walker_leaves_no_gaps() -> None:
    spec = GridSpec(0.05, 200, 60)
    ob = PredictedObstacle.discs(1, [[1.0, 1.5], [8.0, 1.5]], [0.2, 0.2], [0.0, 1.0])
    layer = DynamicLayer(spec)
    layer.mark([ob], 0.0, 1.0)
    assert layer.blocked(0.0)[30, 20:160].all()


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"slow_factor": 1.5}, "slow_factor"),
        ({"pause_distance": 3.0}, "must not exceed"),
        ({"ttl_s": -1.0}, "ttl_s"),
        ({"policy": "swerve"}, "policy"),
    ],
)
def test_config_errors(kwargs: dict[str, object], words: str) -> None:
    with pytest.raises(InputError, match=words):
        ReplanConfig(**kwargs)  # type: ignore[arg-type]


def test_step_without_goal_and_bad_provider() -> None:
    spec, cost = corridor()
    r = Replanner(spec, lambda: cost)
    assert r.step(0.0, (1.0, 1.0)).action == "idle"
    with pytest.raises(StateError):
        r._plan(np.array([1.0, 1.0]), 0.0, "x", with_dynamic=False)
    bad = Replanner(spec, lambda: cost.astype(np.int16))
    with pytest.raises(InputError, match="expected uint8"):
        bad.set_goal((1.0, 2.0), (9.0, 2.0), 0.0)


def test_person_crossing_pauses_then_replans_and_arrives(tmp_path: Path) -> None:
    """The paper's behaviour in a 10 m corridor: a person crosses ahead of the robot."""
    spec, cost = corridor()
    cfg = ReplanConfig()
    r = Replanner(spec, lambda: cost, cfg)
    tracker = PeopleTracker(TrackerConfig())
    rng = np.random.default_rng(0)
    xy = np.array([1.0, 2.0])
    r.set_goal(xy, (9.0, 2.0), 0.0)
    dt, speed = 0.1, 0.5
    actions = []
    min_clearance = math.inf
    pictured = False
    for k in range(400):
        t = k * dt
        person = np.array([4.0, 3.6 - 0.4 * max(0.0, t - 2.0)])  # walks down across the corridor
        visible = 0.2 < person[1] < 3.8
        tracker.update(t, (person + rng.normal(0, 0.03, 2))[None] if visible else np.zeros((0, 2)))
        d = r.step(t, xy, obstacles_from_tracker(tracker, t, cfg))
        actions.append(d.action)
        if d.action == "pause" and not pictured:
            png = replan_picture(r, t, xy, obstacles_from_tracker(tracker, t, cfg), d).save(
                tmp_path / "pause.png"
            )
            pictured = True
            img = np.asarray(Image.open(png))
            assert (
                (img[..., 0] > 200)
                & (img[..., 1] > 100)
                & (img[..., 1] < 200)
                & (img[..., 2] < 120)
            ).any()  # the orange blocked cells are drawn
        if d.action == "arrived":
            break
        if visible:
            min_clearance = min(min_clearance, float(np.hypot(*(person - xy))))
        assert d.path is not None
        xy = advance(d.path.points, xy, speed * d.speed_scale * dt)
    assert actions[-1] == "arrived"
    assert pictured
    first_pause = actions.index("pause")
    assert "slow" in actions[:first_pause] or "pause" in actions[: first_pause + 1]
    # after the pause ends the robot replans (the paper's order), then moves on
    assert "replan" in actions[first_pause:]
    assert min_clearance > cfg.person_radius + 0.2
    assert len(r.latencies) == len(r.events) >= 2
    assert all(lat > 0 for lat in r.latencies)
    assert r.events[0].reason == "new goal"
    assert any(e.reason == "the corridor is clear" and e.success for e in r.events)
    stats = r.latency_stats()
    assert stats["count"] == len(r.events)
    assert stats["max_s"] < 1.0


def test_policy_replan_goes_around_a_standing_person() -> None:
    spec, cost = corridor(10.0, 6.0)
    cfg = ReplanConfig(policy="replan")
    r = Replanner(spec, lambda: cost, cfg)
    xy = np.array([1.0, 3.0])
    first = r.set_goal(xy, (9.0, 3.0), 0.0)
    assert np.abs(first.points[:, 1] - 3.0).max() < 0.1  # straight line
    person = PredictedObstacle.discs(7, [[3.5, 3.0]], [0.6])
    d = r.step(0.0, xy, [person])
    assert d.action == "replan"
    assert d.latency_s is not None and d.latency_s > 0
    assert d.path is not None
    dense = spec.cell_to_world(d.path.dense_cells())
    assert np.hypot(*(dense - [3.5, 3.0]).T).min() > 0.6 - 0.05
    # the same step under the paper's policy slows instead (the person is 2.5 m ahead... slow zone)
    r2 = Replanner(spec, lambda: cost, ReplanConfig())
    r2.set_goal(xy, (9.0, 3.0), 0.0)
    near = PredictedObstacle.discs(7, [[2.8, 3.0]], [0.3])
    d2 = r2.step(0.0, xy, [near])
    assert d2.action == "slow"
    assert d2.speed_scale == 0.5
    assert d2.conflict_distance == pytest.approx(1.5, abs=0.1)


def test_long_pause_goes_around() -> None:
    spec, cost = corridor(10.0, 6.0)
    cfg = ReplanConfig(max_pause_s=2.0)
    r = Replanner(spec, lambda: cost, cfg)
    xy = np.array([1.0, 3.0])
    r.set_goal(xy, (9.0, 3.0), 0.0)
    person = PredictedObstacle.discs(1, [[1.8, 3.0]], [0.4])
    acts = [r.step(0.1 * k, xy, [person]).action for k in range(25)]
    assert acts[0] == "pause"
    assert "replan" in acts
    assert acts.index("replan") >= 19  # after about max_pause_s
    assert r.events[-1].reason.startswith("paused")


def test_map_change_and_deviation_trigger_replans() -> None:
    spec, cost = corridor(10.0, 6.0)
    current = {"cost": cost}
    r = Replanner(spec, lambda: current["cost"])
    xy = np.array([1.0, 3.0])
    r.set_goal(xy, (9.0, 3.0), 0.0)
    wall = cost.copy()
    wall[40:80, 100] = 254  # a new obstacle across the old path (x = 5 m)
    current["cost"] = wall
    d = r.step(0.1, xy)
    assert d.action == "replan"
    assert "map now blocks" in d.reason
    assert d.path is not None
    dense = d.path.dense_cells()
    assert (wall[dense[:, 1], dense[:, 0]] == 0).all()
    d = r.step(0.2, xy + np.array([0.0, 1.5]))  # pushed 1.5 m sideways
    assert d.action == "replan"
    assert "off the path" in d.reason


def test_blocked_goal_then_recovers() -> None:
    spec, cost = corridor(10.0, 4.0)
    closed = cost.copy()
    closed[:, 100] = 254
    current = {"cost": closed}
    r = Replanner(spec, lambda: current["cost"])
    with pytest.raises(NoPathError):
        r.set_goal((1.0, 2.0), (9.0, 2.0), 0.0)
    assert r.state == "blocked"
    d = r.step(0.1, (1.0, 2.0))
    assert d.action == "blocked"
    assert d.speed_scale == 0.0
    assert not r.events[-1].success
    current["cost"] = cost  # the door opens
    d = r.step(0.2, (1.0, 2.0))
    assert d.action == "replan"
    assert r.events[-1].success
