"""``augmap hmd ...``: the headset mesh as a mapping sensor, from the command line."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from augmap.errors import InputError

hmd_app = typer.Typer(help="AR headset meshes: project into a 2D layer.", no_args_is_help=True)


def _floor(value: str) -> float | None:
    if value == "auto":
        return None
    try:
        z = float(value)
    except ValueError:
        raise InputError(f"--floor must be a height in metres or 'auto', got {value!r}") from None
    if not math.isfinite(z):
        raise InputError(f"--floor must be finite, got {value!r}")
    return z


@hmd_app.command("project")
def project(
    mesh_path: Annotated[Path, typer.Argument(metavar="MESH", help="OBJ, PLY, GLB/GLTF or STL")],
    out: Annotated[Path, typer.Option("--out", help="output map YAML (image + PNG beside it)")],
    map_yaml: Annotated[
        Optional[Path],  # noqa: UP045 - typer needs Optional
        typer.Option("--map", help="robot map YAML: the output gets exactly its grid"),
    ] = None,
    resolution: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option("--resolution", help="cell size (m) of a grid covering the mesh [0.05]"),
    ] = None,
    up: Annotated[
        str,
        typer.Option(
            "--up", help="mesh up axis: x, y, z, -x, -y, -z, or auto (the floor's normal)"
        ),
    ] = "z",
    left_handed: Annotated[
        bool, typer.Option("--left-handed", help="mesh is left-handed (Unity): mirror Z")
    ] = False,
    transform: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--transform", help="4x4 mesh -> map matrix file (instead of --up)"),
    ] = None,
    band: Annotated[
        tuple[float, float],
        typer.Option("--band", help="obstacle band ZMIN ZMAX above the floor (m)"),
    ] = (0.05, 1.8),
    floor: Annotated[str, typer.Option("--floor", help="floor height Z (m) or 'auto'")] = "auto",
    mode: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option("--mode", help="rays | full [rays with --poses, else full]"),
    ] = None,
    poses: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--poses", help="head poses: TUM file, folder or .zip of *.pose.txt"),
    ] = None,
    pose_frame: Annotated[
        str,
        typer.Option(
            "--pose-frame", help="head (x forward, z up) | optical (camera: z forward, y down)"
        ),
    ] = "head",
    every: Annotated[int, typer.Option("--every", help="use every N-th pose")] = 1,
    max_distance: Annotated[
        float, typer.Option("--max-distance", help="max horizontal ray distance (m)")
    ] = 5.0,
    heading_cone: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option("--heading-cone", help="gaze cone apex angle (deg); default: full sweep"),
    ] = None,
    backend: Annotated[
        str, typer.Option("--backend", help="ray engine: auto | embree | open3d | numpy")
    ] = "auto",
    map_mode: Annotated[
        str, typer.Option("--map-mode", help="map_server mode: trinary | scale | raw")
    ] = "trinary",
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", help="no progress (stderr)")] = False,
) -> None:
    """Project a headset mesh into a 2D layer and write it as a nav2 map (+ PNG)."""
    import numpy as np

    from augmap.grid.mapio import MODES as MAP_MODES
    from augmap.grid.mapio import read_map
    from augmap.hmd.mesh import load_mesh_with_report
    from augmap.hmd.poses import read_poses, transform_poses
    from augmap.hmd.project import grid_for_mesh, project_mesh, summary, write_result
    from augmap.hmd.sensor import HmdSensorConfig, optical_to_head

    if map_yaml is not None and resolution is not None:
        raise InputError("give --map or --resolution, not both")
    if pose_frame not in ("head", "optical"):
        raise InputError(f"--pose-frame must be head or optical, got {pose_frame!r}")
    if map_mode not in MAP_MODES:
        raise InputError(f"--map-mode must be one of {', '.join(MAP_MODES)}, got {map_mode!r}")
    if every < 1:
        raise InputError(f"--every must be >= 1, got {every}")
    chosen = mode or ("rays" if poses is not None else "full")
    if chosen not in ("rays", "full"):
        raise InputError(f"--mode must be rays or full, got {chosen!r}")
    if chosen == "rays" and poses is None:
        raise InputError("--mode rays needs --poses")
    series = read_poses(poses) if chosen == "rays" and poses is not None else None
    up_near = None
    if up == "auto" and series is not None and len(series):
        # the heads are upright on average: head z, or the optical frame's -y
        col = series.poses[:, :3, 2] if pose_frame == "head" else -series.poses[:, :3, 1]
        up_near = col.mean(axis=0)
    mesh, report = load_mesh_with_report(
        mesh_path, up=up, left_handed=left_handed, transform=transform, up_near=up_near
    )
    if report.dropped:
        from augmap.hmd.mesh import drop_summary

        typer.echo(
            f"warning: {mesh_path}: dropped {report.dropped} of "
            f"{report.faces + report.dropped} faces ("
            + drop_summary(
                report.dropped_out_of_range, report.dropped_nonfinite, report.dropped_degenerate
            )
            + ")",
            err=True,
        )
    from augmap.hmd.upaxis import up_warning

    warn = up_warning(mesh, "--transform" if transform is not None else f"--up {up}")
    if warn:
        typer.echo(f"warning: {warn}", err=True)
    if map_yaml is not None:
        spec = read_map(map_yaml).spec
    else:
        spec = grid_for_mesh(mesh, 0.05 if resolution is None else resolution)
    cfg = HmdSensorConfig(
        z_min=band[0],
        z_max=band[1],
        floor_z=_floor(floor),
        max_distance=max_distance,
        heading_cone=None if heading_cone is None else math.radians(heading_cone),
    )
    heads = None
    skipped = 0
    if series is not None and poses is not None:
        skipped = len(series.skipped)
        first = series.skipped[0] if skipped else ("", "")
        if skipped:
            typer.echo(
                f"warning: {poses}: skipped {skipped} malformed pose{'s' if skipped != 1 else ''}"
                f" (the first, {first[0]}: {first[1]})",
                err=True,
            )
        series = series.every(every)
        if len(series) == 0:
            why = f" (the first skipped, {first[0]}: {first[1]})" if skipped else ""
            raise InputError(f"{poses}: no usable poses{why}")
        m = np.asarray(report.transform, dtype=np.float64)
        heads = transform_poses(m, series.poses)
        if pose_frame == "optical":
            heads = optical_to_head(heads)
    from augmap.progress import Progress

    rays = chosen == "rays" and heads is not None
    with Progress(
        "hmd project",
        total=len(heads) if rays and heads is not None else None,
        unit="sweeps" if rays else "",
        enabled=not quiet,
    ) as prog:
        result = project_mesh(
            mesh,
            spec,
            chosen,
            cfg,
            heads,
            backend,
            progress=(lambda done, _total: prog.update(done)) if rays else None,
        )
    yaml_path, png = write_result(
        result, out, map_mode=map_mode, title=f"hmd {chosen}: {mesh_path.name}"
    )
    info = summary(result, report, skipped)
    info["yaml"] = str(yaml_path)
    info["png"] = str(png)
    est = mesh.metadata.get("up_estimate")
    if est is not None:
        info["up_found"] = list(est.up)
    if as_json:
        typer.echo(json.dumps(info))
    else:
        typer.echo(
            f"wrote {yaml_path} and {png}: {spec.width} x {spec.height} at {spec.resolution} m, "
            f"{info['occupied']} occupied, {info['free']} free, {info['unknown']} unknown "
            f"({chosen}, floor {result.floor_z:.3f} m"
            + (f", {result.sweeps} sweeps, {result.engine}" if chosen == "rays" else "")
            + ")"
        )


def register(app: typer.Typer) -> None:
    """Add ``augmap hmd ...`` to the root command."""
    app.add_typer(hmd_app, name="hmd")
