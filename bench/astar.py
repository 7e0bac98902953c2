"""Navigation benchmarks: A* time per plan against pyastar2d, replanning latency, fuzzy decisions.

One JSON object per line: {"bench", "value", "unit", "peer", "ratio", ...}; ratio = ours / peer
(lower is better for times). Every figure is measured in this run, on the same inputs:

- ``astar_<grid>_8conn``: augmap's A* as the issue defines it (8-connected, diagonal steps of
  length sqrt(2), no corner cutting, Euclidean heuristic) against ``pyastar2d.astar_path`` with
  ``allow_diagonal=True``. The peer solves an easier problem: its diagonal step costs the same as
  a straight one, it cuts corners, and its Chebyshev heuristic is exact on such a grid, so it
  expands far fewer cells; its paths are not shortest in metres. ``expanded`` says how many cells
  augmap closed; ``..._octile`` repeats with the octile heuristic (augmap's default since it is
  tighter and still admissible; ``default_heuristic`` marks the row that uses the default). Both
  lines are printed so the paper's Euclidean figure is never hidden behind the faster one.
  These grids are binary, so augmap's default search is jump point search (``search`` says
  which ran; ``expanded`` then counts jump points); ``..._plain`` repeats with
  ``jump_points=False``, i.e. cell-by-cell A*, which is what graded (inflated) costmaps get.
- ``astar_<grid>_4conn``: the same graph for both (4-connected unit steps, Manhattan heuristic):
  the like-for-like comparison of the two implementations.
- ``replan_latency_classroom``: mean latency of Replanner replans on the paper's 9 x 5.5 m
  classroom at 5 cm, beside the paper's reported 0.42 s.
- ``fuzzy_decision``: one fuzzy avoidance decision against scikit-fuzzy's ControlSystemSimulation.

Grids: 1000^2 and 4000^2 cells with random rectangular obstacles (20% fill, fixed seed), start and
goal in opposite corners; the real maps in ../shared/datasets/maps (trinary; unknown is an
obstacle) between two far-apart free cells of the largest free region.
Run: ``.venv/bin/python bench/astar.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from augmap.datasets import dataset_path
from augmap.grid.mapio import read_map
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams, build_costmap
from augmap.nav.astar import AStarConfig, AStarPlanner

PAPER_REPLAN_S = 0.42
U8 = npt.NDArray[np.uint8]


def emit(**kw: object) -> None:
    print(json.dumps(kw), flush=True)


def best_of(fns: list[Callable[[], object]], repeat: int) -> list[tuple[float, object]]:
    """Best wall time (s) of each function over ``repeat`` interleaved rounds (after one warm-up
    call each), so that load from other processes hits both sides alike; with the last result."""
    outs = [fn() for fn in fns]
    best = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[i] = fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return list(zip(best, outs, strict=True))


def random_grid(
    n: int, seed: int, fill: float = 0.2
) -> tuple[U8, tuple[int, int], tuple[int, int]]:
    rng = np.random.default_rng(seed)
    cost = np.zeros((n, n), np.uint8)
    k = int(n * n * fill / 17.0**2)
    xs, ys = rng.integers(0, n, k), rng.integers(0, n, k)
    ws, hs = rng.integers(4, 30, k), rng.integers(4, 30, k)
    for x, y, w, h in zip(xs, ys, ws, hs, strict=True):  # building the input, not timed
        cost[y : y + h, x : x + w] = 254
    cost[:8, :8] = 0
    cost[-8:, -8:] = 0
    return cost, (1, 1), (n - 2, n - 2)


def far_pair(cost: U8) -> tuple[tuple[int, int], tuple[int, int]]:
    from scipy import ndimage

    lab, _ = ndimage.label(cost == 0)
    biggest = int(np.argmax(np.bincount(lab.ravel())[1:])) + 1
    iy, ix = np.nonzero(lab == biggest)
    a, b = int(np.argmin(ix + iy)), int(np.argmax(ix + iy))
    return (int(ix[a]), int(iy[a])), (int(ix[b]), int(iy[b]))


def bench_grid(name: str, cost: U8, s: tuple[int, int], g: tuple[int, int], repeat: int) -> None:
    import pyastar2d

    spec = GridSpec(0.05, cost.shape[1], cost.shape[0])
    weights = np.where(cost >= 253, np.inf, 1.0).astype(np.float32)
    # pyastar2d takes (row, col) = (iy, ix)
    ps, pg = (s[1], s[0]), (g[1], g[0])
    cases = (
        (8, "euclidean", True, True),
        (8, "octile", True, True),
        (8, "euclidean", True, False),
        (8, "octile", True, False),
        (4, "manhattan", False, True),
    )
    for conn, heur, peer_diag, jump in cases:
        cfg = AStarConfig(connectivity=conn, heuristic=heur, jump_points=jump)  # type: ignore[arg-type]
        planner = AStarPlanner(cfg)
        search = "jump point search" if jump and planner._uniform_multiplier(cost) > 0 else "A*"
        (ours, path), (peer, ppath) = best_of(
            [
                lambda p=planner: p.plan_cells(cost, spec, s, g),
                lambda d=peer_diag: pyastar2d.astar_path(weights, ps, pg, allow_diagonal=d),
            ],
            repeat,
        )
        assert ppath is not None
        suffix = (
            f"{conn}conn" + ("_octile" if heur == "octile" else "") + ("" if jump else "_plain")
        )
        steps = np.diff(np.asarray(ppath, dtype=np.float64), axis=0)
        peer_len = float(np.hypot(steps[:, 0], steps[:, 1]).sum()) * spec.resolution
        emit(
            bench=f"astar_{name}_{suffix}",
            value=round(ours, 6),
            unit="s",
            peer=f"pyastar2d {'8' if peer_diag else '4'}-connected",
            peer_value=round(peer, 6),
            ratio=round(ours / peer, 3),
            expanded=path.expanded,  # type: ignore[attr-defined]
            length_m=round(path.length_m, 3),  # type: ignore[attr-defined]
            peer_length_m=round(peer_len, 3),
            cells=int(cost.size),
            heuristic=heur,
            default_heuristic=heur == AStarConfig().heuristic,
            search=search,
            paper_replan_s=PAPER_REPLAN_S,
        )


def bench_maps(repeat: int) -> None:
    maps = [
        ("willow_garage", "willow_garage", "willow-2010-02-18-0.10.yaml"),
        ("hbrs_c069", "hbrs_brsu_c069", "map.yaml"),
    ]
    for name, folder, file in maps:
        p = dataset_path("maps", folder, file)
        if p is None:
            print(f"skip: dataset maps/{folder}/{file} is absent", file=sys.stderr)
            continue
        m = read_map(p)
        cost = build_costmap(m.data, m.spec, CostmapParams(robot_radius=0.0, inflation_radius=0.0))
        s, g = far_pair(cost)
        bench_grid(name, cost, s, g, 3 * repeat)  # millisecond plans: more rounds against noise


def bench_replan(repeat: int) -> None:
    """The paper's classroom: a person steps onto the path; time each replan around them."""
    from augmap.nav.replan import PredictedObstacle, ReplanConfig, Replanner

    spec = GridSpec(0.05, 180, 110)
    occ = np.zeros(spec.shape, np.int8)
    occ[0, :] = occ[-1, :] = 100
    occ[:, 0] = occ[:, -1] = 100
    rng = np.random.default_rng(3)
    for _ in range(12):  # desks
        x, y = rng.integers(10, 160), rng.integers(10, 90)
        occ[y : y + 12, x : x + 24] = 100
    occ[45:65, 5:15] = 0
    occ[45:65, 165:175] = 0
    cost = build_costmap(occ, spec, CostmapParams(robot_radius=0.2, inflation_radius=0.5))
    r = Replanner(spec, lambda: cost, ReplanConfig(policy="replan"))
    start, goal = np.array([0.5, 2.75]), np.array([8.5, 2.75])
    lat = []
    for k in range(max(4 * repeat, 10)):
        r.set_goal(start, goal, float(k))
        path = r.path
        assert path is not None
        dense = spec.cell_to_world(path.dense_cells())
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
        ahead = dense[int(np.searchsorted(arc, 1.5 + 0.1 * (k % 5)))]  # 1.5-1.9 m ahead
        ob = PredictedObstacle.discs(1, [ahead], [0.5])
        d = r.step(float(k), start, [ob])
        if d.latency_s is not None:
            lat.append(d.latency_s)
        r.dynamic.clear()
    value = statistics.mean(lat)
    emit(
        bench="replan_latency_classroom",
        value=round(value, 6),
        unit="s",
        peer="paper (Chiang & Huang 2026) mean replanning",
        peer_value=PAPER_REPLAN_S,
        ratio=round(value / PAPER_REPLAN_S, 5),
        replans=len(lat),
        cells=int(cost.size),
    )


def bench_fuzzy(repeat: int) -> None:
    from skfuzzy import control as ctrl

    from augmap.nav.fuzzy import FuzzyController

    fc = FuzzyController()
    cfg = fc.config
    import skfuzzy as fuzz

    D = ctrl.Antecedent(np.linspace(0, cfg.max_range, 301), "distance")
    A = ctrl.Antecedent(np.linspace(0, 180, 361), "angle")
    L = ctrl.Consequent(cfg.output_universe(), "left")
    R = ctrl.Consequent(cfg.output_universe(), "right")
    for k, p in cfg.distance_sets.items():
        D[k] = fuzz.trapmf(D.universe, list(p))
    for k, p in cfg.angle_sets.items():
        A[k] = fuzz.trapmf(A.universe, list(p))
    for k, p in cfg.output_sets.items():
        L[k] = fuzz.trapmf(L.universe, list(p))
        R[k] = fuzz.trapmf(R.universe, list(p))
    sim = ctrl.ControlSystemSimulation(
        ctrl.ControlSystem(
            [ctrl.Rule(D[d] & A[a], (L[lo], R[ro])) for (d, a), (lo, ro) in cfg.rules.items()]
        )
    )
    rng = np.random.default_rng(0)
    ds, angs = rng.uniform(0, 3, 2000), rng.uniform(0, 180, 2000)
    fc.decide(1.0, 90.0)
    t0 = time.perf_counter()
    for d, a in zip(ds, angs, strict=True):
        fc.decide(float(d), float(a))
    ours = (time.perf_counter() - t0) / ds.size
    n_peer = 50 if repeat <= 2 else 200
    t0 = time.perf_counter()
    for d, a in zip(ds[:n_peer], angs[:n_peer], strict=True):
        sim.input["distance"] = d
        sim.input["angle"] = a
        sim.compute()
    peer = (time.perf_counter() - t0) / n_peer
    emit(
        bench="fuzzy_decision",
        value=round(ours * 1e6, 3),
        unit="us",
        peer="scikit-fuzzy ControlSystemSimulation",
        peer_value=round(peer * 1e6, 1),
        ratio=round(ours / peer, 6),
        budget_us=50,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grids and few repeats")
    args = ap.parse_args()
    repeat = 2 if args.quick else 5
    sizes = (300, 1000) if args.quick else (1000, 4000)
    from rich.console import Console
    from rich.progress import Progress

    with Progress(transient=True, console=Console(stderr=True)) as prog:
        task = prog.add_task("nav benchmarks", total=len(sizes) + 3)
        for i, n in enumerate(sizes):
            cost, s, g = random_grid(n, seed=10 + i)
            bench_grid(f"random{n}", cost, s, g, repeat if n <= 1000 else max(1, repeat // 2))
            prog.advance(task)
        bench_maps(repeat)
        prog.advance(task)
        bench_replan(repeat)
        prog.advance(task)
        bench_fuzzy(repeat)
        prog.advance(task)


if __name__ == "__main__":
    main()
