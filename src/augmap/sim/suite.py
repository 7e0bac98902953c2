"""A suite, not a world: the whole loop on generated worlds, per world and the worst case.

``augmap demo --suite N`` (and ``bench/demo_suite.py``) generates N worlds (the kinds in turn,
seeds counting up), runs the demo in each (``--seeds`` runs per world), and prints one JSON
line per run with its figures and the targets it misses, then one line per kind and one for
the whole suite with the worst case of every figure. Targets, on every run:

- 0 collisions; at least 95 % of the goals reached; every pedestrian encounter avoided;
- all-sources map IoU >= 0.95 and never below the robot-only map's;
- multi-view semantic completeness >= 0.94; pinhole object position error <= 0.031 m.

Runs go to worker processes (``jobs``); each run writes its demo outputs (report, metrics,
collision pictures) under ``OUT/<world>-s<seed>/`` and its world file beside them.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from augmap.errors import InputError

TARGETS: dict[str, tuple[str, float]] = {
    "collisions": ("max", 0.0),
    "reached_ratio": ("min", 0.95),
    "avoided_ratio": ("min", 1.0),
    "iou_all": ("min", 0.95),
    "iou_gain": ("min", 0.0),
    "completeness": ("min", 0.94),
    "position_error_m": ("max", 0.031),
}
"""figure -> (worst is the max or the min, target it must meet on every run)."""


@dataclass(frozen=True)
class SuiteRun:
    """One run of the suite: a generated world (kind, world seed) and a run seed."""

    kind: str
    world_seed: int
    seed: int


def plan_suite(n: int, kinds: Sequence[str], seeds: int = 1, first_seed: int = 0) -> list[SuiteRun]:
    """N worlds, the kinds in turn (seeds 0, 1, ... of each), each run with ``seeds`` seeds."""
    from augmap.sim.generate import KINDS

    for k in kinds:
        if k not in KINDS:
            raise InputError(f"--kinds: unknown world kind {k!r} (known: {', '.join(KINDS)})")
    if n < 1 or seeds < 1 or not kinds:
        raise InputError(f"--suite needs N >= 1 worlds, seeds >= 1 and kinds, got {n}, {seeds}")
    runs = []
    for i in range(n):
        kind = kinds[i % len(kinds)]
        ws = first_seed + i // len(kinds)
        for s in range(seeds):
            runs.append(SuiteRun(kind, ws, s))
    return runs


def run_figures(m: dict[str, Any]) -> dict[str, Any]:
    """The suite's figures of one run's metrics.json."""
    nav = m["navigation"]
    trials = max(int(nav["trials"]), 1)
    enc = int(nav["pedestrian_encounters"])
    iou = m["map_iou"]
    pe = m["object_position_error_m"]["pinhole"]["mean"]
    comp = m["semantic_completeness"]["multi_view"]
    ev = m["events"]

    def num(v: Any) -> float:
        return float(v) if v is not None else math.nan

    return {
        "trials": int(nav["trials"]),
        "reached": int(nav["reached_goal"]),
        "reached_ratio": round(nav["reached_goal"] / trials, 4),
        "collisions": int(nav["collisions"]),
        "collisions_by_kind": nav.get("collisions_by_kind", {}),
        "encounters": enc,
        "avoided": int(nav["avoided"]),
        "avoided_ratio": round(nav["avoided"] / enc, 4) if enc else 1.0,
        "gave_way": int(nav.get("gave_way", 0)),
        "iou_all": num(iou["all"]),
        "iou_robot": num(iou["robot_only"]),
        "iou_gain": round(num(iou["all"]) - num(iou["robot_only"]), 4),
        "completeness": num(comp),
        "position_error_m": num(pe),
        "slam_ate_m": num(m.get("slam_ate_m")),
        "change_precision": num(ev.get("precision")),
        "change_recall": num(ev.get("recall")),
        "false_reports": int(ev.get("false_reports", 0) or 0),
        "loop_hz": num(m["timing"]["loop_hz"]),
    }


def missed(fig: dict[str, Any]) -> list[str]:
    """The targets a run's figures miss (NaN misses)."""
    out = []
    for key, (worst, target) in TARGETS.items():
        v = fig.get(key, math.nan)
        bad = not isinstance(v, int | float) or not math.isfinite(v)
        bad = bad or (worst == "max" and v > target + 1e-12)
        bad = bad or (worst == "min" and v < target - 1e-12)
        if bad:
            out.append(key)
    return out


def worst_case(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The worst value of every target figure over the runs, and which run it came from."""
    out: dict[str, Any] = {"runs": len(rows)}
    ok = [r for r in rows if "error" not in r]
    out["errors"] = len(rows) - len(ok)
    for key, (worst, target) in TARGETS.items():
        vals = [(r[key], r["run"]) for r in ok if isinstance(r.get(key), int | float)]
        vals = [(v, name) for v, name in vals if math.isfinite(v)]
        if not vals:
            out[key] = None
            continue
        v, name = (max if worst == "max" else min)(vals, key=lambda p: p[0])
        out[key] = {"worst": v, "run": name, "target": target}
    out["runs_meeting_all_targets"] = sum(1 for r in ok if not r["missed"])
    out["total_collisions"] = sum(r["collisions"] for r in ok)
    out["total_false_reports"] = sum(r.get("false_reports", 0) for r in ok)
    return out


def _one(run: SuiteRun, out: str, trials: int | None) -> dict[str, Any]:
    """Generate the world and run the demo in it (in a worker process)."""
    from augmap.sim.demo import DemoConfig, run_demo
    from augmap.sim.generate import write_world
    from augmap.sim.world import load_world

    name = f"{run.kind}_{run.world_seed}"
    folder = Path(out) / f"{name}-s{run.seed}"
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    wpath = write_world(run.kind, run.world_seed, folder / "world.yaml")
    world = load_world(wpath)
    cfg = DemoConfig(world=str(wpath), seed=run.seed, trials=trials, out=folder, mcap=False)
    try:
        res = run_demo(world, cfg)
        m = res.metrics
    except Exception as e:  # a failed run is a row of the suite, not the end of it
        mp = folder / "metrics.json"
        if not mp.exists():
            return {
                "run": f"{name}-s{run.seed}",
                "kind": run.kind,
                "world_seed": run.world_seed,
                "seed": run.seed,
                "error": f"{type(e).__name__}: {e}",
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        m = json.loads(mp.read_text())
    fig = run_figures(m)
    return {
        "run": f"{name}-s{run.seed}",
        "kind": run.kind,
        "world_seed": run.world_seed,
        "seed": run.seed,
        **fig,
        "missed": missed(fig),
        "wall_s": round(time.perf_counter() - t0, 1),
        "report": str(folder / "report.html"),
    }


def run_suite(
    runs: Sequence[SuiteRun],
    out: str | Path,
    trials: int | None = None,
    jobs: int = 1,
    emit: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run every run (``jobs`` worker processes); ``emit`` gets each row as it finishes.

    Returns ``{"rows": [...], "by_kind": {kind: worst case}, "worst": worst case}``.
    """
    Path(out).mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    jobs = max(1, min(jobs, len(runs), os.cpu_count() or 1))
    if jobs == 1:
        for r in runs:
            row = _one(r, str(out), trials)
            rows.append(row)
            if emit is not None:
                emit(row)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futs = [pool.submit(_one, r, str(out), trials) for r in runs]
            for f in as_completed(futs):
                row = f.result()
                rows.append(row)
                if emit is not None:
                    emit(row)
    rows.sort(key=lambda r: (r["kind"], r["world_seed"], r["seed"]))
    kinds = sorted({r["kind"] for r in rows})
    by_kind = {k: worst_case([r for r in rows if r["kind"] == k]) for k in kinds}
    return {"rows": rows, "by_kind": by_kind, "worst": worst_case(rows)}
