"""``augmap plan``: A* on a map_server map (optionally inflated into a nav2 costmap)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from augmap.errors import InputError


def parse_xy(text: str, option: str) -> tuple[float, float]:
    """'X,Y' in metres -> (x, y); the message names the option and the value."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2:
        raise InputError(f"{option}: expected X,Y in metres, got {text!r}")
    try:
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"{option}: expected X,Y in metres, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError(f"{option}: coordinates must be finite, got {text!r}")
    return x, y


def plan_command(
    map_yaml: Annotated[Path, typer.Argument(help="map_server YAML file")],
    start: Annotated[str, typer.Option("--start", help="start X,Y in the map frame (m)")],
    goal: Annotated[str, typer.Option("--goal", help="goal X,Y in the map frame (m)")],
    out: Annotated[Path, typer.Option("--out", help="PATH.json to write (a PNG goes beside it)")],
    robot_radius: Annotated[
        float, typer.Option("--robot-radius", help="inscribed radius (m): 253 around obstacles")
    ] = 0.0,
    inflation_radius: Annotated[
        float, typer.Option("--inflation-radius", help="nav2 inflation radius (m)")
    ] = 0.0,
    cost_scaling_factor: Annotated[
        float, typer.Option("--cost-scaling-factor", help="nav2 exponential decay (1/m)")
    ] = 3.0,
    cost_weight: Annotated[
        float, typer.Option("--cost-weight", help="w in step x (1 + w cost / 252)")
    ] = 2.0,
    connectivity: Annotated[int, typer.Option("--connectivity", help="4 or 8")] = 8,
    allow_unknown: Annotated[
        bool, typer.Option("--allow-unknown", help="plan through unknown cells")
    ] = False,
    no_smooth: Annotated[
        bool, typer.Option("--no-smooth", help="keep the raw cell path (no shortcuts)")
    ] = False,
) -> None:
    """Plan with A*; write PATH.json (length_m, cost, cells, points, expanded, time_s) + PNG."""
    import time

    import numpy as np

    from augmap.grid.mapio import read_map
    from augmap.grid.render import MapPicture
    from augmap.merge.costmap import build_costmap
    from augmap.nav.astar import AStarConfig, AStarPlanner, smooth_path

    s = parse_xy(start, "--start")
    g = parse_xy(goal, "--goal")
    m = read_map(map_yaml)
    cost = build_costmap(
        m.data,
        m.spec,
        robot_radius=robot_radius,
        inflation_radius=inflation_radius,
        cost_scaling_factor=cost_scaling_factor,
        unknown="unknown",
    )
    cfg = AStarConfig(
        connectivity=connectivity, cost_weight=cost_weight, allow_unknown=allow_unknown
    )
    planner = AStarPlanner(cfg)
    planner.warmup()
    t0 = time.perf_counter()
    path = planner.plan(cost, m.spec, s, g)
    raw = path
    if not no_smooth:
        path = smooth_path(path, cost, m.spec)
    elapsed = time.perf_counter() - t0
    doc = {
        "map": str(map_yaml),
        "start": list(s),
        "goal": list(g),
        **path.to_dict(),
        "time_s": elapsed,
        "raw_length_m": raw.length_m,
        "raw_cost": raw.cost,
        "raw_cells": len(raw),
        "config": {
            "connectivity": connectivity,
            "cost_weight": cost_weight,
            "allow_unknown": allow_unknown,
            "robot_radius": robot_radius,
            "inflation_radius": inflation_radius,
            "cost_scaling_factor": cost_scaling_factor,
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    pic = MapPicture.of_costmap(m.spec, cost)
    if not no_smooth:
        pic.path(raw.points, colour=(150, 190, 255), width=1, label="A* cells (before smoothing)")
    pic.path(path.points, colour=(0, 110, 255), width=2, label="path")
    pic.point(np.asarray(s), colour=(0, 170, 0), radius=4, label="start")
    pic.point(np.asarray(g), colour=(220, 0, 0), radius=4, label="goal")
    pic.title(
        f"A* {path.length_m:.2f} m, cost {path.cost:.2f}, {path.expanded} expanded, "
        f"{elapsed * 1000:.1f} ms"
    )
    png = pic.save(out.with_suffix(".png"))
    typer.echo(
        f"path {path.length_m:.2f} m ({len(path)} points, {path.expanded} cells expanded, "
        f"{elapsed * 1000:.1f} ms): wrote {out} and {png}"
    )


def register(app: typer.Typer) -> None:
    app.command("plan")(plan_command)
