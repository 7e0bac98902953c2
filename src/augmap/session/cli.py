"""``augmap session check DB`` and ``augmap session repair DB --out NEW``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

session_app = typer.Typer(
    help="Check and repair session databases (augmap serve --db).", no_args_is_help=True
)


@session_app.command("check")
def check(db: Annotated[Path, typer.Argument(help="session SQLite file")]) -> None:
    """List every damaged part of a session database (read-only); exit 1 if there is any."""
    from augmap.session.repair import check_database

    c = check_database(db)
    counts = ", ".join(f"{n} {k}" for k, n in sorted(c.counts.items()))
    if not c.problems:
        typer.echo(f"{db}: ok ({counts or 'empty'})")
        return
    typer.echo(f"{db}: damaged, {len(c.problems)} problem(s):")
    for p in c.problems:
        typer.echo(f"  - {p}")
    typer.echo(f"readable: {counts or 'nothing on the grid'}")
    typer.echo(f"`augmap session repair {db} --out NEW.sqlite` keeps every readable part")
    raise typer.Exit(1)


@session_app.command("repair")
def repair(
    db: Annotated[Path, typer.Argument(help="damaged session SQLite file (not changed)")],
    out: Annotated[Path, typer.Option("--out", help="the new, repaired database")],
) -> None:
    """Write every readable edit, layer and object of DB into a new database OUT."""
    from augmap.session.repair import repair_database

    report = repair_database(db, out)
    typer.echo(f"wrote {report.out}")
    for k in report.kept:
        typer.echo(f"kept: {k}")
    for f in report.fixed:
        typer.echo(f"fixed: {f}")
    for d in report.dropped:
        typer.echo(f"dropped: {d}")
    if not (report.dropped or report.fixed):
        typer.echo("nothing was damaged")


def register(app: typer.Typer) -> None:
    """Add ``augmap session`` (check, repair) to the command line."""
    app.add_typer(session_app, name="session")
