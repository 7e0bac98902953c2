"""``augmap slam`` and ``augmap eval relations``: thin wrappers over :mod:`augmap.slam`."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from augmap.errors import InputError

eval_app = typer.Typer(help="Evaluate results against ground truth.", no_args_is_help=True)


def slam(
    log: Annotated[Path, typer.Argument(help="CARMEN log (.clf/.log, .gz/.bz2) or ROS bag")],
    out: Annotated[Path, typer.Option("--out", help="output folder")],
    config: Annotated[Optional[Path], typer.Option("--config", help="YAML config")] = None,  # noqa: UP045
    resolution: Annotated[Optional[float], typer.Option(help="cell size (m)")] = None,  # noqa: UP045
    frame: Annotated[str, typer.Option(help="trajectory frame: robot | laser")] = "robot",
    skip_bad_lines: Annotated[
        bool, typer.Option("--skip-bad-lines", help="count malformed lines, do not stop")
    ] = False,
    max_scans: Annotated[Optional[int], typer.Option(help="use the first N scans")] = None,  # noqa: UP045
    no_loop_closure: Annotated[
        bool, typer.Option("--no-loop-closure", help="local SLAM only")
    ] = False,
    scan_topic: Annotated[Optional[str], typer.Option(help="bag: LaserScan topic")] = None,  # noqa: UP045
    odom_topic: Annotated[Optional[str], typer.Option(help="bag: Odometry topic")] = None,  # noqa: UP045
    quiet: Annotated[bool, typer.Option("--quiet", help="no progress bar")] = False,
    angle_increment: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="replace the scans' beam spacing (deg), when the log's is wrong"),
    ] = None,
    mcap: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="record scans, trajectory and the growing map as MCAP (Foxglove)"),
    ] = None,
) -> None:
    """Build a map and a trajectory from a laser log: map.yaml/pgm/png, trajectory.txt (TUM),
    posegraph.json, stats.json."""
    from augmap.slam.config import SlamConfig
    from augmap.slam.run import load_scans, run_mapper, write_outputs

    if frame not in ("robot", "laser"):
        raise InputError(f"--frame must be robot or laser, got {frame!r}")
    if max_scans is not None and max_scans <= 0:
        raise InputError(f"--max-scans must be > 0, got {max_scans}")
    if resolution is not None and not (math.isfinite(resolution) and resolution > 0):
        raise InputError(f"--resolution must be a positive cell size in metres, got {resolution}")
    cfg = SlamConfig.from_yaml(config) if config is not None else SlamConfig()
    changes: dict[str, object] = {}
    if resolution is not None:
        changes["resolution"] = resolution
    if no_loop_closure:
        changes["loop_enabled"] = False
    if changes:
        cfg = cfg.replace(**changes)
    loaded = load_scans(
        log,
        skip_bad_lines=skip_bad_lines,
        scan_topic=scan_topic,
        odom_topic=odom_topic,
        angle_increment_deg=angle_increment,
    )
    scans = loaded.scans[:max_scans] if max_scans else loaded.scans
    if loaded.bad_lines:
        n = len(loaded.bad_lines)
        typer.echo(
            f"warning: skipped {n} malformed line{'s' if n != 1 else ''} "
            f"(the first: {loaded.bad_lines[0][1]})",
            err=True,
        )
    if loaded.stopped:
        typer.echo(f"warning: {loaded.stopped}", err=True)
    rec = None
    if mcap is not None:
        if mcap.suffix.lower() != ".mcap":
            raise InputError(f"--mcap {mcap}: the recording must be an .mcap file")
        from augmap.viewer.slamrec import SlamRecording

        rec = SlamRecording(mcap)
    on_scan = rec.on_scan if rec is not None else None
    from augmap.progress import Progress

    with Progress("slam", total=len(scans), unit="scans", enabled=not quiet) as prog:
        mapper, stats = run_mapper(
            scans, cfg, progress=None if quiet else prog.update, on_scan=on_scan
        )
    if rec is not None:
        typer.echo(f"wrote {rec.finish(mapper)}", err=True)
    stats["input"] = str(log)
    stats["bad_lines"] = len(loaded.bad_lines)
    if loaded.stopped:
        stats["stopped"] = loaded.stopped
    paths = write_outputs(mapper, out, stats, frame=frame, resolution=resolution)
    rep = stats["report"]
    big = rep["largest_correction"]
    typer.echo(
        f"{stats['scans']} scans, {stats['inserted']} inserted, {stats['wall_s']:.1f} s wall, "
        f"real-time factor {stats['realtime_factor']}"
    )
    typer.echo(
        f"loop closures: {rep['loop_closures_accepted']} kept, {rep['loop_closures_removed']} "
        f"removed as inconsistent ({rep['loop_searches']} searches); largest correction "
        f"{big['m']:.3f} m / {big['deg']:.2f} deg"
        + (f" at scan {big['scan']}" if big["scan"] is not None else "")
    )
    typer.echo(
        f"weak matches: {rep['weak_matches']['count']} scans; odometry steps rejected: "
        f"{rep['odometry_rejected']['count']}"
    )
    for w in rep["warnings"]:
        typer.echo(f"warning: {w}", err=True)
    typer.echo(f"wrote {paths['map']}, {paths['trajectory']}, {paths['png']}")


@eval_app.command("relations")
def eval_relations(
    trajectory: Annotated[Path, typer.Argument(help="TUM trajectory (t x y z qx qy qz qw)")],
    relations: Annotated[Path, typer.Argument(help="relations file (t1 t2 x y z roll pitch yaw)")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
    stamps_from: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            "--stamps-from",
            help="CARMEN log or bag whose i-th scan's timestamp replaces the trajectory's i-th "
            "(to score a trajectory whose stamps were rewritten, e.g. from a converted bag)",
        ),
    ] = None,
    max_missing: Annotated[
        float,
        typer.Option(help="largest share of relations allowed without a matching pose (0..1)"),
    ] = 0.01,
) -> None:
    """Relation error of a trajectory (Kuemmerle et al. 2009): mean/std translation and rotation.

    Exits with status 2 when no relation, or more than --max-missing of them, finds its two
    poses in the trajectory (wrong log, swapped arguments, or rewritten timestamps)."""
    from augmap.slam.evaluate import (
        evaluate_relations,
        looks_like_tum,
        read_relations,
        read_tum,
        relation_report,
        restamp,
        unmatched_cause,
    )

    if not 0.0 <= max_missing <= 1.0:
        raise InputError(f"--max-missing must be in [0, 1], got {max_missing}")
    if looks_like_tum(relations) and not looks_like_tum(trajectory):
        raise InputError(
            f"{relations} looks like a TUM trajectory and {trajectory} does not: the arguments "
            "seem swapped (TRAJECTORY first, RELATIONS second)"
        )
    traj = read_tum(trajectory)
    rel = read_relations(relations)
    if stamps_from is not None:
        from augmap.slam.run import load_scans

        traj = restamp(traj, [s.timestamp_text for s in load_scans(stamps_from).scans], stamps_from)
    res = relation_report(evaluate_relations(traj, rel))
    total = res["n"] + res["missing"]
    if res["n"] == 0 or res["missing"] > max_missing * total:
        cause = unmatched_cause(traj, rel, trajectory, relations)
        raise InputError(
            f"{res['n']} of {total} relations of {relations} found both poses in {trajectory} "
            f"({res['missing']} missing, at most {max_missing:.0%} allowed): {cause}"
        )
    if as_json:
        typer.echo(json.dumps(res))
        return
    typer.echo(f"relations: {res['n']} matched, {res['missing']} missing")
    typer.echo(
        f"translation: {res['trans_mean']:.4f} +- {res['trans_std']:.4f} m "
        f"(squared {res['trans2_mean']:.6f} m^2)"
    )
    typer.echo(
        f"rotation:    {res['rot_mean']:.3f} +- {res['rot_std']:.3f} deg "
        f"(squared {res['rot2_mean']:.4f} deg^2)"
    )


def register(app: typer.Typer) -> None:
    """Add ``augmap slam`` and ``augmap eval`` to the command line."""
    app.command("slam")(slam)
    app.add_typer(eval_app, name="eval")
