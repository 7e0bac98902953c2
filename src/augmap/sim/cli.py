"""``augmap demo``: the collaborative loop on a simulated world (thin over augmap.sim.demo)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer


def register(app: typer.Typer) -> None:
    """Add the ``demo`` and ``world`` commands to the root app."""
    world_app = typer.Typer(
        help="Simulated worlds: generate them, check them, draw them.", no_args_is_help=True
    )
    app.add_typer(world_app, name="world")

    @world_app.command("generate")
    def world_generate(
        kind: Annotated[str, typer.Option(help="office | warehouse | classroom | corridor")],
        seed: Annotated[int, typer.Option(min=0, help="layout seed")] = 0,
        out: Annotated[Path, typer.Option(help="the world YAML file to write")] = Path(
            "world.yaml"
        ),
        png: Annotated[
            Optional[Path],  # noqa: UP045 - typer needs Optional here
            typer.Option(help="also draw the world (ground truth, routes, people) as PNG"),
        ] = None,
    ) -> None:
        """Generate a world of a kind from a seed (format: docs/world-format.md)."""
        import json

        from augmap.sim.generate import write_world
        from augmap.sim.world import load_world

        p = write_world(kind, seed, out)
        w = load_world(p)  # what was written reads back
        if png is not None:
            from augmap.sim.pictures import world_picture

            world_picture(w, png)
        typer.echo(
            json.dumps(
                {
                    "world": str(p),
                    "kind": kind,
                    "seed": seed,
                    "size_m": list(w.size),
                    "rooms_visited": len(w.robot.patrol),
                    "objects": len(w.objects),
                    "people": len(w.people),
                    "vehicles": len(w.vehicles),
                    "holes": len(w.holes),
                    "changes": len(w.changes),
                }
            )
        )

    @world_app.command("show")
    def world_show(
        world: Annotated[str, typer.Argument(help="built-in world name or a world YAML file")],
        png: Annotated[Path, typer.Option(help="the PNG to write")] = Path("world.png"),
    ) -> None:
        """Check a world file and draw it (ground truth, routes, people, vehicles, changes)."""
        from augmap.sim.pictures import world_picture
        from augmap.sim.scenarios import resolve_world

        typer.echo(str(world_picture(resolve_world(world), png)))

    @app.command("demo")
    def demo(
        world: Annotated[str, typer.Option(help="built-in world name or a world YAML file")] = (
            "classroom"
        ),
        seed: Annotated[int, typer.Option(help="random seed (noise, detector, people)")] = 0,
        trials: Annotated[
            Optional[int],  # noqa: UP045 - typer needs Optional here
            typer.Option(min=0, help="patrol trials (legs of the loop); default: the world's, 20"),
        ] = None,
        out: Annotated[Path, typer.Option(help="output folder")] = Path("demo-out"),
        quiet: Annotated[bool, typer.Option("--quiet", help="no progress display")] = False,
        mcap: Annotated[
            bool, typer.Option("--mcap/--no-mcap", help="write DIR/run.mcap (open in Foxglove)")
        ] = True,
        suite: Annotated[
            Optional[int],  # noqa: UP045 - typer needs Optional here
            typer.Option(
                min=1,
                help="run N generated worlds instead (the kinds in turn); prints one JSON line "
                "per run, per kind and the worst case",
            ),
        ] = None,
        kinds: Annotated[
            str, typer.Option(help="--suite: world kinds, comma-separated")
        ] = "office,warehouse,classroom",
        seeds: Annotated[int, typer.Option(min=1, help="--suite: runs (seeds) per world")] = 1,
        jobs: Annotated[int, typer.Option(min=1, help="--suite: worker processes")] = 2,
    ) -> None:
        """Run robot SLAM + headset + human edits + semantics + patrol in a simulated world.

        Writes DIR/report.html, DIR/metrics.json, the maps (nav2 YAML + PGM), PNG pictures,
        DIR/objects.geojson, DIR/events.jsonl, DIR/session.sqlite and DIR/run.mcap (the whole
        run for Foxglove: scans, poses, the maps as they grow, objects, edits, people, plans,
        events).
        """
        import json

        from rich.console import Console

        if suite is not None:
            _suite(suite, kinds, seeds, trials, jobs, out, quiet)
            return

        from augmap.errors import InputError
        from augmap.sim.demo import DemoConfig, run_demo
        from augmap.sim.scenarios import resolve_world

        if not 0 <= seed < 2**63:
            raise InputError(f"--seed must be a whole number from 0 to 2^63 - 1, got {seed}")
        w = resolve_world(world)
        cfg = DemoConfig(world=world, seed=seed, trials=trials, out=out, mcap=mcap)
        console = Console(stderr=True)
        from augmap.progress import Progress

        if quiet:
            result = run_demo(w, cfg)
        else:
            with Progress("demo", unit="s") as prog:  # simulated seconds

                def update(phase: str, done: float, total: float, msg: str) -> None:
                    prog.update(done, total, msg, phase=phase)

                result = run_demo(w, cfg, update)
        m = result.metrics
        nav = m["navigation"]
        console.print(
            f"map IoU robot_only {m['map_iou']['robot_only']:.3f} -> all "
            f"{m['map_iou']['all']:.3f}; completeness {m['semantic_completeness']['single_view']}"
            f" -> {m['semantic_completeness']['multi_view']}; trials {nav['reached_goal']}/"
            f"{nav['trials']} reached, {nav['collisions']} collisions; real-time factor "
            f"{m['timing']['realtime_factor']}"
        )
        typer.echo(
            json.dumps(
                {
                    "report": str(result.files["report.html"]),
                    "metrics": str(result.files["metrics"]),
                }
            )
        )


def _suite(
    n: int, kinds: str, seeds: int, trials: int | None, jobs: int, out: Path, quiet: bool
) -> None:
    """``augmap demo --suite N``: JSON lines on stdout, progress on stderr."""
    import json
    import time

    from rich.console import Console

    from augmap.sim.suite import plan_suite, run_suite

    runs = plan_suite(n, [k.strip() for k in kinds.split(",") if k.strip()], seeds)
    console = Console(stderr=True)
    out.mkdir(parents=True, exist_ok=True)
    lines = (out / "suite.jsonl").open("w", encoding="utf-8")
    t0 = time.perf_counter()
    done = [0]

    def emit(row: dict[str, Any]) -> None:
        done[0] += 1
        text = json.dumps(row)
        typer.echo(text)
        lines.write(text + "\n")
        lines.flush()
        if not quiet:
            miss = [str(x) for x in row.get("missed", ["error"])]
            console.print(
                f"[{done[0]}/{len(runs)}] {row['run']}: "
                + ("all targets met" if not miss else f"missed {', '.join(miss)}")
                + f" ({time.perf_counter() - t0:.0f} s)"
            )

    res = run_suite(runs, out, trials, jobs, emit)
    for kind, worst in res["by_kind"].items():
        text = json.dumps({"kind": kind, "worst": worst})
        typer.echo(text)
        lines.write(text + "\n")
    text = json.dumps({"suite": len(runs), "worst": res["worst"]})
    typer.echo(text)
    lines.write(text + "\n")
    lines.close()
