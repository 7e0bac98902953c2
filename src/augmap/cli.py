"""The ``augmap`` command: a thin typer layer over the library.

Each package listed in :data:`AREAS` adds its commands through a module ``augmap.<area>.cli``
exposing ``register(app)``; heavy imports happen inside the commands, so ``augmap --help`` stays
fast.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from augmap import __version__
from augmap.errors import AugmapError

app = typer.Typer(
    name="augmap",
    help="Collaborative, human-augmented, semantic 2D mapping and navigation for mobile robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
map_app = typer.Typer(help="Inspect, convert and draw nav2 map_server maps.", no_args_is_help=True)
app.add_typer(map_app, name="map")

#: The packages with a ``cli`` module whose ``register(app)`` adds their commands.
AREAS = ("slam", "hmd", "merge", "semantic", "nav", "sim", "server", "link", "session", "fleet")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"augmap {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        Optional[bool],  # noqa: UP045 - typer needs Optional here
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = None,
    limit: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(
            "--limit",
            metavar="NAME=VALUE",
            help="Raise an input limit, e.g. max_image_pixels=4e8 (repeatable; see "
            "augmap.limits for names and defaults, or set AUGMAP_<NAME>).",
        ),
    ] = None,
) -> None:
    """augmap: robot SLAM + AR headset + human edits + semantics -> one map to navigate on."""
    if limit:
        from augmap import limits

        limits.set_limits(**dict(limits.parse_assignment(a) for a in limit))


@map_app.command("info")
def map_info(
    map_yaml: Annotated[Path, typer.Argument(help="map_server YAML file")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Size, resolution, origin and free/occupied/unknown counts under the file's own mode."""
    from augmap.grid.mapio import read_map

    m = read_map(map_yaml)
    info = {
        "width": m.spec.width,
        "height": m.spec.height,
        "resolution": m.spec.resolution,
        "origin": list(m.spec.origin),
        "mode": m.mode,
        "negate": m.negate,
        "occupied_thresh": m.occupied_thresh,
        "free_thresh": m.free_thresh,
        "image": str(m.image_path),
        **m.counts(),
    }
    if as_json:
        typer.echo(json.dumps(info))
        return
    w_m, h_m = m.spec.size_m
    typer.echo(
        f"{map_yaml}: {m.spec.width} x {m.spec.height} cells at {m.spec.resolution} m "
        f"({w_m:.2f} x {h_m:.2f} m), origin {list(m.spec.origin)}, mode {m.mode}"
    )
    typer.echo(f"free {info['free']}, occupied {info['occupied']}, unknown {info['unknown']}")


@map_app.command("convert")
def map_convert(
    src: Annotated[Path, typer.Argument(help="input map YAML")],
    dst: Annotated[Path, typer.Argument(help="output map YAML (image written beside it)")],
    mode: Annotated[str, typer.Option(help="trinary | scale | raw")] = "trinary",
) -> None:
    """Re-write a map in another map_server mode."""
    from augmap.grid.mapio import MODES, read_map, write_map

    if mode not in MODES:
        raise typer.BadParameter(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    m = read_map(src)
    if mode == "trinary":
        out = write_map(dst, m.data, m.spec, mode=mode)
    else:
        out = write_map(dst, m.data, m.spec, mode, m.occupied_thresh, m.free_thresh)
    typer.echo(f"wrote {out}")


@map_app.command("show")
def map_show(
    map_yaml: Annotated[Path, typer.Argument(help="map_server YAML file")],
    out: Annotated[Path, typer.Option("--out", help="picture to write: .png, .jpg, .pdf or .svg")],
) -> None:
    """Draw a map (free white, occupied black, unknown blue-grey) with a legend and scale bar."""
    from augmap.grid.mapio import read_map
    from augmap.grid.render import picture_format, save_layer_png

    picture_format(out)  # refuse an unknown suffix before reading the map
    m = read_map(map_yaml)
    save_layer_png(
        out,
        m.spec,
        m.data,
        title=f"{map_yaml.name}: {m.spec.width} x {m.spec.height} cells at {m.spec.resolution:g} m",
    )
    typer.echo(f"wrote {out}")


def _register_areas() -> None:
    for area in AREAS:
        importlib.import_module(f"augmap.{area}.cli").register(app)


_register_areas()


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main() -> None:
    """Console entry point: library errors become one clear line and exit code 2.

    Anything else that escapes is a bug in augmap: it is reported in one line with exit code 1
    (``AUGMAP_TRACEBACK=1`` shows the traceback instead).
    """
    try:
        app()
    except AugmapError as e:
        typer.echo(f"error: {_one_line(str(e))}", err=True)
        sys.exit(2)
    except MemoryError:
        if os.environ.get("AUGMAP_TRACEBACK"):
            raise
        typer.echo(
            "error: out of memory: an input asked for more memory than this machine has; "
            "this is a bug in augmap's input limits (AUGMAP_TRACEBACK=1 shows where)",
            err=True,
        )
        sys.exit(1)
    except Exception as e:
        if os.environ.get("AUGMAP_TRACEBACK"):
            raise
        typer.echo(
            f"error: internal error ({type(e).__name__}: {_one_line(str(e))[:300]}); this is a "
            "bug in augmap (AUGMAP_TRACEBACK=1 shows the traceback)",
            err=True,
        )
        sys.exit(1)


if __name__ == "__main__":
    main()
