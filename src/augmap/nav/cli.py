"""``augmap plan``: A* on a map_server map inflated into a nav2 costmap."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import numpy.typing as npt
import typer

from augmap.errors import InputError
from augmap.merge.cli import (
    CostScalingOption,
    InflationRadiusOption,
    RobotRadiusOption,
    costmap_params,
)
from augmap.merge.costmap import (
    DEFAULT_COST_SCALING_FACTOR,
    DEFAULT_INFLATION_RADIUS,
    DEFAULT_ROBOT_RADIUS,
)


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


KEEPOUT_NAMES = ("keepout.yaml",)


def resolve_map(map_arg: Path, keepout: str | None) -> tuple[Path, Path | None, str | None]:
    """(map YAML, keep-out mask YAML or None, a notice for the user or None).

    ``map_arg`` is a map YAML or an ``augmap merge`` output folder (its ``augmented.yaml`` and
    ``keepout.yaml``). A keep-out mask written beside the map is used unless ``keepout`` is
    ``"none"``: planning on the augmented map alone would drive through forbidden zones.
    """
    if map_arg.is_dir():
        yaml_path = map_arg / "augmented.yaml"
        if not yaml_path.is_file():
            raise InputError(
                f"{map_arg}: a folder given as the map must be an augmap merge output "
                f"(augmented.yaml is missing)"
            )
    else:
        yaml_path = map_arg
    if keepout is not None and keepout.lower() == "none":
        return yaml_path, None, f"keep-out zones ignored (--keepout none) for {yaml_path}"
    if keepout is not None:
        mask = Path(keepout)
        if not mask.is_file():
            raise InputError(f"--keepout: {mask}: no such file")
        return yaml_path, mask, None
    for name in KEEPOUT_NAMES:
        mask = yaml_path.parent / name
        if mask.is_file() and mask.resolve() != yaml_path.resolve():
            return yaml_path, mask, f"using the keep-out mask {mask} beside the map"
    return yaml_path, None, None


def apply_keepout(cost: npt.NDArray[np.uint8], mask: npt.NDArray[np.int8]) -> int:
    """nav2's KeepoutFilter on a costmap, in place: mask 100 lethal, 1..99 graded; cells changed."""
    m = np.asarray(mask).astype(np.int16)
    lethal = m >= 100
    graded = (m > 0) & ~lethal
    before = cost.copy()
    cost[lethal] = 254
    g = np.rint(m[graded] * 252.0 / 100.0).astype(np.uint8)
    cost[graded] = np.maximum(cost[graded], g)
    return int(np.count_nonzero(before != cost))


def plan_command(
    map_yaml: Annotated[
        Path,
        typer.Argument(
            help="map_server YAML, or an augmap merge output folder (augmented map + keep-out)"
        ),
    ],
    start: Annotated[str, typer.Option("--start", help="start X,Y in the map frame (m)")],
    goal: Annotated[str, typer.Option("--goal", help="goal X,Y in the map frame (m)")],
    out: Annotated[Path, typer.Option("--out", help="PATH.json to write (a PNG goes beside it)")],
    robot_radius: RobotRadiusOption = DEFAULT_ROBOT_RADIUS,
    inflation_radius: InflationRadiusOption = DEFAULT_INFLATION_RADIUS,
    cost_scaling_factor: CostScalingOption = DEFAULT_COST_SCALING_FACTOR,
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
    keepout: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(
            "--keepout",
            help="keep-out filter mask YAML (default: keepout.yaml beside the map; 'none' ignores)",
        ),
    ] = None,
) -> None:
    """Plan with A*; write PATH.json (length_m, cost, cells, points, expanded, time_s) + PNG."""
    import time

    from augmap.grid.mapio import read_map
    from augmap.grid.render import MapPicture
    from augmap.merge.costmap import build_costmap
    from augmap.nav.astar import AStarConfig, AStarPlanner, smooth_path

    s = parse_xy(start, "--start")
    g = parse_xy(goal, "--goal")
    map_yaml, mask_yaml, notice = resolve_map(map_yaml, keepout)
    if notice:
        typer.echo(notice, err=True)
    m = read_map(map_yaml)
    params = costmap_params(robot_radius, inflation_radius, cost_scaling_factor)
    cost = build_costmap(m.data, m.spec, params)
    kept = 0
    if mask_yaml is not None:
        mask = read_map(mask_yaml)
        if mask.spec != m.spec:
            raise InputError(
                f"{mask_yaml}: the keep-out mask's grid ({mask.spec.width} x {mask.spec.height} "
                f"at {mask.spec.resolution:g} m, origin {list(mask.spec.origin)}) is not the map's "
                f"({m.spec.width} x {m.spec.height} at {m.spec.resolution:g} m, origin "
                f"{list(m.spec.origin)})"
            )
        kept = apply_keepout(cost, mask.data)
        for name, (x, y) in (("--start", s), ("--goal", g)):
            ix, iy = m.spec.world_to_cell(np.array([[x, y]]))[0]
            inside = 0 <= ix < m.spec.width and 0 <= iy < m.spec.height
            if inside and mask.data[iy, ix] >= 100:
                raise InputError(f"{name} ({x:g}, {y:g}) is inside a keep-out zone ({mask_yaml})")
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
        "keepout": str(mask_yaml) if mask_yaml is not None else None,
        "keepout_cells": kept,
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
            **params.to_json(),
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    pic = MapPicture.of_costmap(m.spec, cost)
    if mask_yaml is not None:
        pic.tint(mask.data >= 100, (200, 0, 200), 0.35, label="keep-out zone")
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
    """Add ``augmap plan`` to the command line."""
    app.command("plan")(plan_command)
