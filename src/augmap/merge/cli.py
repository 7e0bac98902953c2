"""``augmap merge``: robot map + HMD map + human edits -> augmented map, costmap, keep-out mask."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional, cast

import typer

from augmap.errors import InputError
from augmap.merge.costmap import (
    DEFAULT_COST_SCALING_FACTOR,
    DEFAULT_INFLATION_RADIUS,
    DEFAULT_ROBOT_RADIUS,
    UNKNOWN_OPTIONS,
    CostmapParams,
    UnknownAs,
)

if TYPE_CHECKING:
    from augmap.merge.objects import ObjectFootprint

# The costmap options every command that builds a costmap takes (merge, plan, serve), with the
# defaults of CostmapParams.
RobotRadiusOption = Annotated[
    float,
    typer.Option(
        "--robot-radius", help="inscribed radius of the robot (m): cost 253 this close to obstacles"
    ),
]
InflationRadiusOption = Annotated[
    float, typer.Option("--inflation-radius", help="how far costs decay around obstacles (m)")
]
CostScalingOption = Annotated[
    float, typer.Option("--cost-scaling-factor", help="nav2 exponential decay of costs (1/m)")
]
UnknownOption = Annotated[
    str, typer.Option("--unknown", help="unknown cells in the costmap: unknown | free | lethal")
]


def costmap_params(
    robot_radius: float = DEFAULT_ROBOT_RADIUS,
    inflation_radius: float = DEFAULT_INFLATION_RADIUS,
    cost_scaling_factor: float = DEFAULT_COST_SCALING_FACTOR,
    unknown: str = "unknown",
) -> CostmapParams:
    """The costmap parameters of a command's options (a bad value names its option)."""
    if unknown not in UNKNOWN_OPTIONS:
        raise InputError(f"--unknown must be one of {', '.join(UNKNOWN_OPTIONS)}, got {unknown!r}")
    for option, v in (
        ("--robot-radius", robot_radius),
        ("--inflation-radius", inflation_radius),
        ("--cost-scaling-factor", cost_scaling_factor),
    ):
        if not (v >= 0 and v < float("inf")):
            raise InputError(f"{option} must be a finite number >= 0, got {v}")
    return CostmapParams(
        robot_radius, inflation_radius, cost_scaling_factor, cast(UnknownAs, unknown)
    )


def merge(
    robot: Annotated[Path, typer.Option("--robot", help="robot map (map_server YAML)")],
    out: Annotated[Path, typer.Option("--out", help="output folder")],
    hmd: Annotated[Optional[Path], typer.Option("--hmd", help="HMD map (map_server YAML)")] = None,  # noqa: UP045
    edits: Annotated[Optional[Path], typer.Option("--edits", help="EDITS.json")] = None,  # noqa: UP045
    objects: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            "--objects",
            help="objects.geojson (as augmap semantic project and augmap demo write it) or "
            'OBJECTS.json: {"objects": [{id, class_name, polygon, action}]}',
        ),
    ] = None,
    policy: Annotated[
        str,
        typer.Option("--policy", help="default | human>hmd>robot | human>robot | max | robot_only"),
    ] = "default",
    robot_radius: RobotRadiusOption = DEFAULT_ROBOT_RADIUS,
    inflation_radius: InflationRadiusOption = DEFAULT_INFLATION_RADIUS,
    cost_scaling_factor: CostScalingOption = DEFAULT_COST_SCALING_FACTOR,
    unknown: UnknownOption = "unknown",
    author: Annotated[str, typer.Option("--author", help="author of edits that name none")] = "cli",
) -> None:
    """Merge layers into augmented.yaml/.pgm, costmap.yaml/.png (nav2's published scaling, raw
    mode), keepout.yaml/.pgm + keepout_filter_info.yaml, merged.png (colours by source),
    provenance.png, costmap_view.png and stats.json."""

    from augmap.edits.ops import load_edits_file
    from augmap.grid.mapio import read_map
    from augmap.grid.resample import rehome_layer
    from augmap.merge.policy import Policy
    from augmap.session import Session
    from augmap.session.bundle import write_nav2_bundle

    pol = Policy.parse(policy)
    params = costmap_params(robot_radius, inflation_radius, cost_scaling_factor, unknown)
    robot_map = read_map(robot)
    spec = robot_map.spec
    parsed = load_edits_file(edits) if edits is not None else []
    objs = _load_objects(objects) if objects is not None else []
    session = Session(spec, policy=pol.value, costmap=params)
    session.set_robot_map(robot_map.data)
    if hmd is not None:
        hmd_map = read_map(hmd)
        session.set_hmd_layer(rehome_layer(hmd_map.data, hmd_map.spec, spec, -1))
    if parsed:
        try:
            session.apply_edits(parsed, author=author)
        except InputError as e:
            raise InputError(f"{edits}: {e}") from None
    if objs:
        session.set_objects(objs)

    write_nav2_bundle(
        session,
        out,
        stats={
            "robot": str(robot),
            "hmd": str(hmd) if hmd else None,
            "edits": len(parsed),
            "objects": len(objs),
        },
    )
    typer.echo(
        f"wrote {out}/augmented.yaml, costmap.yaml, keepout.yaml, merged.png, provenance.png"
    )


def _load_objects(path: Path) -> list[ObjectFootprint]:
    from augmap.semantic.export import read_objects

    return read_objects(path)


def register(app: typer.Typer) -> None:
    """Add ``augmap merge`` to the command line."""
    app.command("merge")(merge)
