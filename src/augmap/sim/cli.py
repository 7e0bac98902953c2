"""``augmap demo``: the collaborative loop on a simulated world (thin over augmap.sim.demo)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the ``demo`` command to the root app."""

    @app.command("demo")
    def demo(
        world: Annotated[str, typer.Option(help="built-in world name or a world YAML file")] = (
            "classroom"
        ),
        seed: Annotated[int, typer.Option(help="random seed (noise, detector, people)")] = 0,
        trials: Annotated[int, typer.Option(min=0, help="patrol trials (legs of the loop)")] = 20,
        out: Annotated[Path, typer.Option(help="output folder")] = Path("demo-out"),
        quiet: Annotated[bool, typer.Option("--quiet", help="no progress display")] = False,
        mcap: Annotated[
            bool, typer.Option("--mcap/--no-mcap", help="write DIR/run.mcap (open in Foxglove)")
        ] = True,
    ) -> None:
        """Run robot SLAM + headset + human edits + semantics + patrol in a simulated world.

        Writes DIR/report.html, DIR/metrics.json, the maps (nav2 YAML + PGM), PNG pictures,
        DIR/objects.geojson, DIR/events.jsonl, DIR/session.sqlite and DIR/run.mcap (the whole
        run for Foxglove: scans, poses, the maps as they grow, objects, edits, people, plans,
        events).
        """
        import json

        from rich.console import Console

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
