"""A* on nav2 costmaps: optimality against scipy's Dijkstra, obstacles, errors, smoothing."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest
import scipy.sparse as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra

from augmap.errors import AugmapError, InputError
from augmap.grid.spec import GridSpec
from augmap.nav.astar import (
    AStarConfig,
    AStarPlanner,
    NoPathError,
    path_cost,
    plan,
    smooth_path,
)


def reference_graph(cost: npt.NDArray[np.uint8], cfg: AStarConfig) -> sp.csr_matrix:
    """The same graph A* searches, built independently with numpy for scipy's Dijkstra."""
    H, W = cost.shape
    m = cfg.multipliers()[cost]
    ok = np.isfinite(m)
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, vals = [], [], []
    moves = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    if cfg.connectivity == 8:
        moves += [(1, 1), (-1, 1), (1, -1), (-1, -1)]
    for dx, dy in moves:
        ys, xs = np.mgrid[0:H, 0:W]
        nx, ny = xs + dx, ys + dy
        inside = (nx >= 0) & (nx < W) & (ny >= 0) & (ny < H)
        valid = inside & ok
        nxc, nyc = np.clip(nx, 0, W - 1), np.clip(ny, 0, H - 1)
        valid &= ok[nyc, nxc]
        if dx and dy:
            valid &= ok[ys, nxc] & ok[nyc, xs]
        step = math.hypot(dx, dy)
        w = step * 0.5 * (m + m[nyc, nxc])
        rows.append(idx[valid])
        cols.append(idx[nyc, nxc][valid])
        vals.append(w[valid])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    v = np.concatenate(vals)
    return sp.csr_matrix((v, (r, c)), shape=(H * W, H * W))


@st.composite
def grids(draw: st.DrawFn) -> tuple[npt.NDArray[np.uint8], tuple[int, int], tuple[int, int]]:
    h = draw(st.integers(2, 14))
    w = draw(st.integers(2, 14))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    cost = rng.integers(0, 253, size=(h, w)).astype(np.uint8)
    cost[rng.random((h, w)) < 0.5] = 0
    blocked = rng.random((h, w)) < draw(st.floats(0.0, 0.45))
    cost[blocked] = rng.choice(np.array([253, 254, 255], dtype=np.uint8), size=int(blocked.sum()))
    s = (int(rng.integers(0, w)), int(rng.integers(0, h)))
    g = (int(rng.integers(0, w)), int(rng.integers(0, h)))
    cost[s[1], s[0]] = 0
    cost[g[1], g[0]] = 0
    return cost, s, g


@settings(max_examples=200, deadline=None)
@given(
    grids(),
    st.sampled_from([4, 8]),
    st.sampled_from([0.0, 1.0, 3.0]),
    st.booleans(),
    st.sampled_from(["octile", "euclidean", "manhattan"]),
)
def test_cost_equals_dijkstra(
    case: tuple[npt.NDArray[np.uint8], tuple[int, int], tuple[int, int]],
    connectivity: int,
    weight: float,
    allow_unknown: bool,
    heuristic: str,
) -> None:
    assume(not (heuristic == "manhattan" and connectivity == 8))
    cost, s, g = case
    H, W = cost.shape
    cfg = AStarConfig(
        connectivity=connectivity,
        cost_weight=weight,
        allow_unknown=allow_unknown,
        heuristic=heuristic,
    )  # type: ignore[arg-type]
    spec = GridSpec(1.0, W, H)
    graph = reference_graph(cost, cfg)
    d = dijkstra(graph, directed=True, indices=s[1] * W + s[0])[g[1] * W + g[0]]
    planner = AStarPlanner(cfg)
    if not np.isfinite(d):
        with pytest.raises(NoPathError) as e:
            planner.plan_cells(cost, spec, s, g)
        assert e.value.reason == "unreachable"
        return
    path = planner.plan_cells(cost, spec, s, g)
    assert path.cost == pytest.approx(d, rel=1e-9, abs=1e-9)
    # the returned cells are a real path in that graph with that cost
    assert tuple(path.cells[0]) == s
    assert tuple(path.cells[-1]) == g
    steps = np.abs(np.diff(path.cells, axis=0))
    assert (steps.max(axis=1) <= 1).all() if len(path) > 1 else True
    if connectivity == 4 and len(path) > 1:
        assert (steps.sum(axis=1) == 1).all()
    assert path_cost(path.cells, cost, spec, cfg) == pytest.approx(d, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("heuristic", ["octile", "euclidean"])
def test_long_binary_paths_equal_dijkstra(seed: int, heuristic: str) -> None:
    """Larger binary grids: f takes values a + b sqrt(2) with very many exact ties, which the
    search breaks depth-first up to float rounding; the cost must still be Dijkstra's."""
    rng = np.random.default_rng(seed)
    n = 90
    cost = np.zeros((n, n), np.uint8)
    for _ in range(45):
        x, y = rng.integers(0, n, 2)
        w, h = rng.integers(2, 14, 2)
        cost[y : y + h, x : x + w] = 254
    s, g = (int(rng.integers(0, 10)), int(rng.integers(0, 10))), (n - 1 - seed, n - 2)
    cost[s[1], s[0]] = 0
    cost[g[1], g[0]] = 0
    cfg = AStarConfig(heuristic=heuristic)  # type: ignore[arg-type]
    dist = dijkstra(reference_graph(cost, cfg), directed=True, indices=s[1] * n + s[0])
    d = dist[g[1] * n + g[0]]
    spec = GridSpec(1.0, n, n)
    if not np.isfinite(d):
        with pytest.raises(NoPathError):
            AStarPlanner(cfg).plan_cells(cost, spec, s, g)
        return
    path = AStarPlanner(cfg).plan_cells(cost, spec, s, g)
    assert path.cost == pytest.approx(d, rel=1e-12, abs=1e-12)
    assert path_cost(path.cells, cost, spec, cfg) == pytest.approx(d, rel=1e-9)


@pytest.mark.parametrize("seed", range(40))
def test_jump_points_match_plain_astar(seed: int) -> None:
    """Jump point search (binary / uniform-cost maps) returns a dense, corner-safe path of the
    same optimal cost as plain A*, closing far fewer nodes."""
    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(5, 70, 2))
    cost = np.zeros((h, w), np.uint8)
    if seed % 2:
        cost[rng.random((h, w)) < rng.uniform(0.05, 0.4)] = 254
    else:
        for _ in range(int(rng.integers(1, 25))):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            a, b = (int(v) for v in rng.integers(1, 12, 2))
            cost[y : y + b, x : x + a] = 254
    s = (int(rng.integers(0, w)), int(rng.integers(0, h)))
    g = (int(rng.integers(0, w)), int(rng.integers(0, h)))
    cost[s[1], s[0]] = cost[g[1], g[0]] = 0
    spec = GridSpec(0.1, w, h)
    heur = "euclidean" if seed % 3 == 0 else "octile"
    jps = AStarPlanner(AStarConfig(heuristic=heur))  # type: ignore[arg-type]
    ref = AStarPlanner(AStarConfig(heuristic=heur, jump_points=False))  # type: ignore[arg-type]
    try:
        b = ref.plan_cells(cost, spec, s, g)
    except NoPathError as e:
        assert e.reason == "unreachable"
        with pytest.raises(NoPathError):
            jps.plan_cells(cost, spec, s, g)
        return
    a = jps.plan_cells(cost, spec, s, g)
    assert a.cost == pytest.approx(b.cost, rel=1e-12)
    assert a.length_m == pytest.approx(a.cost, rel=1e-12)
    assert tuple(a.cells[0]) == s and tuple(a.cells[-1]) == g
    if len(a) > 1:
        assert (np.abs(np.diff(a.cells, axis=0)).max(axis=1) == 1).all()
    assert path_cost(a.cells, cost, spec) == pytest.approx(b.cost, rel=1e-9)
    assert a.expanded <= b.expanded


def test_jump_points_only_on_uniform_costmaps() -> None:
    spec = GridSpec(1.0, 40, 30)
    cost = np.zeros(spec.shape, np.uint8)
    cost[5:25, 20] = 254
    binary = AStarPlanner().plan_cells(cost, spec, (2, 15), (38, 15))
    plain = AStarPlanner(AStarConfig(jump_points=False)).plan_cells(cost, spec, (2, 15), (38, 15))
    assert binary.cost == pytest.approx(plain.cost)
    assert binary.expanded < plain.expanded / 5
    graded = cost.copy()
    graded[10:20, 25:30] = 80
    for cfg in (AStarConfig(), AStarConfig(connectivity=4)):
        plain_cfg = replace(cfg, jump_points=False)
        a = AStarPlanner(cfg).plan_cells(graded, spec, (2, 15), (38, 15))
        b = AStarPlanner(plain_cfg).plan_cells(graded, spec, (2, 15), (38, 15))
        assert a.expanded == b.expanded and a.cost == b.cost  # plain A* on both
    # a uniform but non-unit multiplier (every free cell graded alike) still uses jump points
    flat = np.where(cost == 254, 254, 60).astype(np.uint8)
    a = AStarPlanner().plan_cells(flat, spec, (2, 15), (38, 15))
    b = AStarPlanner(AStarConfig(jump_points=False)).plan_cells(flat, spec, (2, 15), (38, 15))
    assert a.cost == pytest.approx(b.cost, rel=1e-12)
    assert a.cost == pytest.approx(binary.cost * (1 + 2.0 * 60 / 252), rel=1e-12)
    assert a.expanded < b.expanded / 5


def test_default_heuristic_is_octile_and_admissible() -> None:
    assert AStarConfig().heuristic == "octile"
    spec = GridSpec(1.0, 50, 40)
    cost = np.zeros(spec.shape, np.uint8)
    # on a free grid octile is the exact distance: only the path's cells (and ties) are closed
    path = AStarPlanner(AStarConfig(jump_points=False)).plan_cells(cost, spec, (0, 0), (49, 30))
    assert path.cost == pytest.approx(19 + 30 * math.sqrt(2))
    assert path.expanded <= 2 * len(path)


@settings(max_examples=40, deadline=None)
@given(grids(), st.sampled_from(["euclidean", "octile"]))
def test_heuristics_agree_on_cost(
    case: tuple[npt.NDArray[np.uint8], tuple[int, int], tuple[int, int]], heuristic: str
) -> None:
    cost, s, g = case
    spec = GridSpec(0.1, cost.shape[1], cost.shape[0])
    base = AStarPlanner(AStarConfig(heuristic="euclidean"))
    other = AStarPlanner(AStarConfig(heuristic=heuristic))  # type: ignore[arg-type]
    try:
        a = base.plan_cells(cost, spec, s, g)
    except NoPathError:
        with pytest.raises(NoPathError):
            other.plan_cells(cost, spec, s, g)
        return
    b = other.plan_cells(cost, spec, s, g)
    assert b.cost == pytest.approx(a.cost, rel=1e-9)


def test_tighter_heuristic_expands_fewer_cells() -> None:
    spec = GridSpec(1.0, 120, 120)
    cost = np.zeros(spec.shape, np.uint8)
    cost[20:100, 60] = 254
    runs = {
        h: AStarPlanner(AStarConfig(heuristic=h)).plan_cells(cost, spec, (5, 50), (115, 70))  # type: ignore[arg-type]
        for h in ("euclidean", "octile")
    }
    assert runs["octile"].cost == pytest.approx(runs["euclidean"].cost)
    assert runs["octile"].expanded < runs["euclidean"].expanded


def test_free_grid_path_is_straight_and_metric() -> None:
    spec = GridSpec(0.05, 100, 60, origin=(-2.0, 1.0, 0.0))
    cost = np.zeros(spec.shape, np.uint8)
    path = plan(cost, spec, (-1.975, 1.025), (2.975, 1.025))
    assert path.length_m == pytest.approx(99 * 0.05)
    assert path.cost == pytest.approx(path.length_m)
    assert (path.cells[:, 1] == 0).all()
    np.testing.assert_allclose(path.points[0], [-1.975, 1.025])
    diag = plan(cost, spec, (-1.975, 1.025), (-1.975 + 40 * 0.05, 1.025 + 40 * 0.05))
    assert diag.length_m == pytest.approx(40 * math.sqrt(2) * 0.05)
    assert len(diag) == 41


def test_graded_cost_detours_and_weight_zero_does_not() -> None:
    spec = GridSpec(1.0, 41, 21)
    cost = np.zeros(spec.shape, np.uint8)
    cost[0:8, 20] = 200  # a costly band with a free gap above it: a detour of ~12 m
    s, g = (2, 2), (38, 2)
    cheap = AStarPlanner(AStarConfig(cost_weight=5.0)).plan_cells(cost, spec, s, g)
    assert (cost[cheap.cells[:, 1], cheap.cells[:, 0]] == 200).any()  # crossing costs ~4 m extra
    costly = AStarPlanner(AStarConfig(cost_weight=30.0)).plan_cells(cost, spec, s, g)
    assert (cost[costly.cells[:, 1], costly.cells[:, 0]] == 0).all()
    shortest = AStarPlanner(AStarConfig(cost_weight=0.0)).plan_cells(cost, spec, s, g)
    assert shortest.length_m == pytest.approx(36.0)
    assert costly.length_m > shortest.length_m


def test_no_corner_cutting() -> None:
    spec = GridSpec(1.0, 3, 3)
    cost = np.zeros(spec.shape, np.uint8)
    cost[1, 0] = 254
    cost[0, 1] = 254  # (0,0) -> (1,1) would squeeze between two obstacles
    with pytest.raises(NoPathError) as e:
        AStarPlanner().plan_cells(cost, spec, (0, 0), (2, 2))
    assert e.value.reason == "unreachable"
    cost[0, 1] = 0
    path = AStarPlanner().plan_cells(cost, spec, (0, 0), (2, 2))
    assert [tuple(c) for c in path.cells[:2]] == [(0, 0), (1, 0)]


def test_unknown_and_inscribed_options() -> None:
    spec = GridSpec(1.0, 9, 3)
    cost = np.zeros(spec.shape, np.uint8)
    cost[:, 4] = 255
    with pytest.raises(NoPathError, match="unreachable"):
        AStarPlanner().plan_cells(cost, spec, (0, 1), (8, 1))
    through = AStarPlanner(AStarConfig(allow_unknown=True)).plan_cells(cost, spec, (0, 1), (8, 1))
    assert through.length_m == pytest.approx(8.0)
    cost[:, 4] = 253
    with pytest.raises(NoPathError):
        AStarPlanner().plan_cells(cost, spec, (0, 1), (8, 1))
    p = AStarPlanner(AStarConfig(lethal_cost=254)).plan_cells(cost, spec, (0, 1), (8, 1))
    assert p.cost > p.length_m


@pytest.mark.parametrize(
    ("start", "goal", "reason", "words"),
    [
        ((-1.0, 0.5), (3.5, 0.5), "start_outside", "start (-1.000, 0.500) m is outside"),
        ((0.5, 0.5), (30.0, 0.5), "goal_outside", "goal (30.000, 0.500) m is outside"),
        ((2.5, 2.5), (0.5, 0.5), "start_blocked", "cost 254, lethal"),
        ((0.5, 0.5), (2.5, 3.5), "goal_blocked", "cost 255, unknown"),
    ],
)
def test_no_path_reasons(
    start: tuple[float, float], goal: tuple[float, float], reason: str, words: str
) -> None:
    spec = GridSpec(1.0, 6, 6)
    cost = np.zeros(spec.shape, np.uint8)
    cost[2, 2] = 254
    cost[3, 2] = 255
    with pytest.raises(NoPathError) as e:
        plan(cost, spec, start, goal)
    assert e.value.reason == reason
    assert words in str(e.value)
    assert isinstance(e.value, AugmapError)


def test_bad_costmap_inputs() -> None:
    spec = GridSpec(1.0, 4, 3)
    with pytest.raises(InputError, match="dtype"):
        plan(np.zeros((3, 4), np.int8), spec, (0.5, 0.5), (2.5, 0.5))
    with pytest.raises(InputError, match=r"shape \(4, 3\)"):
        plan(np.zeros((4, 3), np.uint8), spec, (0.5, 0.5), (2.5, 0.5))
    with pytest.raises(InputError, match="connectivity"):
        AStarConfig(connectivity=6)
    with pytest.raises(InputError, match="manhattan"):
        AStarConfig(heuristic="manhattan")
    with pytest.raises(InputError, match="cost_weight"):
        AStarConfig(cost_weight=-1)


def test_start_equals_goal() -> None:
    spec = GridSpec(0.1, 5, 5)
    p = plan(np.zeros(spec.shape, np.uint8), spec, (0.25, 0.25), (0.22, 0.21))
    assert len(p) == 1
    assert p.length_m == 0.0
    assert p.cost == 0.0


def test_planner_reuses_workspace_across_plans() -> None:
    rng = np.random.default_rng(3)
    spec = GridSpec(1.0, 30, 20)
    planner = AStarPlanner()
    for _ in range(20):
        cost = np.where(rng.random(spec.shape) < 0.25, 254, 0).astype(np.uint8)
        cost[0, 0] = cost[19, 29] = 0
        fresh = AStarPlanner()
        try:
            a = planner.plan_cells(cost, spec, (0, 0), (29, 19))
        except NoPathError:
            with pytest.raises(NoPathError):
                fresh.plan_cells(cost, spec, (0, 0), (29, 19))
            continue
        b = fresh.plan_cells(cost, spec, (0, 0), (29, 19))
        assert a.cost == pytest.approx(b.cost)
        np.testing.assert_array_equal(a.cells, b.cells)


def test_smoothing_shortcuts_stay_safe() -> None:
    rng = np.random.default_rng(7)
    spec = GridSpec(0.05, 120, 80)
    cost = np.zeros(spec.shape, np.uint8)
    for _ in range(25):
        x, y = rng.integers(0, 110), rng.integers(0, 70)
        cost[y : y + rng.integers(3, 12), x : x + rng.integers(3, 12)] = 254
    cost[:3, :3] = 0
    cost[-3:, -3:] = 0
    cfg = AStarConfig(cost_weight=0.0)
    raw = AStarPlanner(cfg).plan_cells(cost, spec, (0, 0), (119, 79))
    sm = smooth_path(raw, cost, spec)
    assert sm.smoothed
    assert len(sm) < len(raw)
    assert sm.length_m <= raw.length_m + 1e-9
    assert sm.cost <= raw.cost + 1e-9
    dense = sm.dense_cells()
    assert (cost[dense[:, 1], dense[:, 0]] == 0).all()
    np.testing.assert_array_equal(sm.cells[0], raw.cells[0])
    np.testing.assert_array_equal(sm.cells[-1], raw.cells[-1])


def test_smoothing_does_not_cut_through_graded_cost() -> None:
    spec = GridSpec(1.0, 30, 30)
    cost = np.zeros(spec.shape, np.uint8)
    cost[5:25, 5:25] = 250
    cost[10:20, 10:20] = 0
    cfg = AStarConfig(cost_weight=10.0)
    raw = AStarPlanner(cfg).plan_cells(cost, spec, (0, 0), (29, 29))
    sm = smooth_path(raw, cost, spec)
    assert sm.cost <= raw.cost + 1e-9
    assert path_cost(sm.cells, cost, spec, cfg) == pytest.approx(sm.cost)


def test_smoothing_keeps_corner_rule() -> None:
    spec = GridSpec(1.0, 5, 5)
    cost = np.zeros(spec.shape, np.uint8)
    cost[2, 1] = 254  # touches the straight line (0,0)->(3,3)... only at a corner
    cost[1, 2] = 254
    raw = AStarPlanner(AStarConfig(cost_weight=0.0)).plan_cells(cost, spec, (0, 0), (4, 4))
    sm = smooth_path(raw, cost, spec)
    dense = sm.dense_cells()
    assert (cost[dense[:, 1], dense[:, 0]] == 0).all()
    assert math.isinf(path_cost(np.array([[0, 0], [3, 3]]), cost, spec))


def test_path_to_dict_round_trips_json() -> None:
    import json

    spec = GridSpec(0.5, 10, 10)
    p = plan(np.zeros(spec.shape, np.uint8), spec, (0.2, 0.2), (4.7, 2.2))
    d = json.loads(json.dumps(p.to_dict()))
    assert d["cells"][0] == [0, 0]
    assert d["cells"][-1] == [9, 4]
    assert d["length_m"] == pytest.approx(p.length_m)
    assert len(d["points"]) == len(d["cells"])
