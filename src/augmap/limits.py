"""Input limits: every size an input file can claim is checked against one of these before memory
is allocated or work proportional to it begins.

A file of a few bytes can declare a 10^11-pixel image, a mesh of 4 * 10^9 faces, a room of
20,000 km or a zip entry of 4 GiB; the readers compare such figures with the limits below and
refuse the input with one clear :class:`~augmap.errors.LimitError` naming the file, the figure
and the limit, instead of starting an allocation the machine cannot hold (or a loop that never
ends). The defaults are far above anything a real map, log, headset mesh or pose archive needs
(each says what it allows in real units); raise one when a real input needs more:

* environment: ``AUGMAP_MAX_IMAGE_PIXELS=400000000 augmap map info big.yaml``;
* command line: ``augmap --limit max_image_pixels=4e8 map info big.yaml`` (repeatable);
* code: ``with augmap.limits.override(max_image_pixels=400_000_000): ...``.

What each limit bounds:

========================  ==============  ======================================================
limit                     default         allows / bounds
========================  ==============  ======================================================
max_image_pixels          100,000,000     a 10,000 x 10,000 map image (500 m square at 5 cm);
                                          checked from the PNG/PGM header before decoding
max_grid_cells            100,000,000     any grid a file's extents ask for (map, mesh, world)
max_coordinate_m          1,000,000       coordinates in logs, meshes, worlds (1000 km)
min_resolution_m          0.0001          cell size of maps and worlds (0.1 mm)
max_mesh_vertices         10,000,000      vertices of one mesh (declared counts checked first)
max_mesh_faces            10,000,000      faces of one mesh
max_text_bytes            64 MiB          a YAML, OBJ or pose text read whole into memory
max_yaml_bytes            8 MiB           a map, world or config YAML (parsing is slow Python)
max_line_bytes            4 MiB           one line of a CARMEN log or relations file
max_log_bytes             8 GiB           decompressed size of one log (about 5 million scans)
max_zip_entries           200,000         entries in a pose archive
max_zip_total_bytes       1 GiB           uncompressed bytes read from one zip
max_world_cells           4,000,000       a simulated world's grid at 5 cm (about 100 m x 100 m)
max_world_objects         100,000         objects, people, changes, edits in a world file
max_world_points          100,000         way points of one path in a world file
========================  ==============  ======================================================
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, fields, replace
from typing import Any

from augmap.errors import LimitError

MiB = 1 << 20
GiB = 1 << 30


@dataclass(frozen=True, slots=True)
class Limits:
    """The input limits in force (see the module doc for what each bounds)."""

    max_image_pixels: int = 100_000_000
    max_grid_cells: int = 100_000_000
    max_coordinate_m: float = 1e6
    min_resolution_m: float = 1e-4
    max_mesh_vertices: int = 10_000_000
    max_mesh_faces: int = 10_000_000
    max_text_bytes: int = 64 * MiB
    max_yaml_bytes: int = 8 * MiB
    max_line_bytes: int = 4 * MiB
    max_log_bytes: int = 8 * GiB
    max_zip_entries: int = 200_000
    max_zip_total_bytes: int = 1 * GiB
    max_world_cells: int = 4_000_000
    max_world_objects: int = 100_000
    max_world_points: int = 100_000


DEFAULTS = Limits()
NAMES: tuple[str, ...] = tuple(f.name for f in fields(Limits))
_overrides: dict[str, float | int] = {}


def env_name(name: str) -> str:
    """The environment variable that sets limit ``name`` (``AUGMAP_MAX_IMAGE_PIXELS``)."""
    return "AUGMAP_" + name.upper()


def _coerce(name: str, value: Any, where: str) -> float | int:
    if name not in NAMES:
        raise LimitError(f"{where}: unknown limit {name!r}; known: {', '.join(NAMES)}")
    default = getattr(DEFAULTS, name)
    try:
        v = float(str(value).replace("_", "")) if not isinstance(value, int | float) else value
    except ValueError:
        raise LimitError(f"{where}: limit {name} must be a number, got {value!r}") from None
    if isinstance(v, bool) or not math.isfinite(float(v)) or float(v) <= 0:
        raise LimitError(f"{where}: limit {name} must be a positive number, got {value!r}")
    if isinstance(default, int):
        if float(v) != math.floor(float(v)) or float(v) > 2**62:
            raise LimitError(f"{where}: limit {name} must be a whole number, got {value!r}")
        return int(v)
    return float(v)


def current() -> Limits:
    """The limits in force: defaults, then ``AUGMAP_*`` environment variables, then overrides."""
    changes: dict[str, Any] = {}
    for name in NAMES:
        raw = os.environ.get(env_name(name))
        if raw is not None and raw.strip():
            changes[name] = _coerce(name, raw.strip(), f"environment {env_name(name)}")
    changes.update(_overrides)
    return replace(DEFAULTS, **changes) if changes else DEFAULTS


def set_limits(**values: Any) -> None:
    """Set limits for the rest of the process (the CLI's ``--limit NAME=VALUE``)."""
    for name, v in values.items():
        _overrides[name] = _coerce(name, v, "limit")


def parse_assignment(text: str) -> tuple[str, float | int]:
    """``NAME=VALUE`` of the ``--limit`` option, checked."""
    name, sep, value = text.partition("=")
    name = name.strip().lower().replace("-", "_")
    if not sep or not name or not value.strip():
        raise LimitError(f"--limit expects NAME=VALUE (e.g. max_image_pixels=4e8), got {text!r}")
    return name, _coerce(name, value.strip(), "--limit")


@contextmanager
def override(**values: Any) -> Iterator[Limits]:
    """Temporarily change limits (tests, library callers): ``with override(max_grid_cells=10):``."""
    saved = dict(_overrides)
    try:
        set_limits(**values)
        yield current()
    finally:
        _overrides.clear()
        _overrides.update(saved)


def how_to_raise(name: str) -> str:
    """The sentence an error adds: how to raise the limit ``name`` (option or environment)."""
    return f"raise it with --limit {name}=N or {env_name(name)}=N"


def refuse(what: str, amount: float, name: str, unit: str = "") -> LimitError:
    """The error for ``what`` needing ``amount`` where limit ``name`` allows less."""
    limit = getattr(current(), name)
    u = f" {unit}" if unit else ""
    return LimitError(
        f"{what}: {_fmt(amount)}{u} exceeds the limit of {_fmt(limit)}{u} ({name}; "
        f"{how_to_raise(name)})"
    )


def check(what: str, amount: float, name: str, unit: str = "") -> None:
    """Raise :class:`LimitError` when ``amount`` is above limit ``name``."""
    if not amount <= getattr(current(), name):  # NaN fails too
        raise refuse(what, amount, name, unit)


def check_coordinates(what: str, lo: float, hi: float) -> None:
    """Coordinates (metres) must be finite and within +-max_coordinate_m."""
    lim = current().max_coordinate_m
    for v in (lo, hi):
        if not math.isfinite(v):
            raise LimitError(f"{what}: coordinate {v!r} is not finite")
        if abs(v) > lim:
            raise LimitError(
                f"{what}: coordinate {_fmt(v)} m is beyond +-{_fmt(lim)} m (max_coordinate_m; "
                f"{how_to_raise('max_coordinate_m')})"
            )


def check_grid(what: str, width: float, height: float, resolution: float | None = None) -> None:
    """A grid of width x height cells (before it is allocated)."""
    if resolution is not None:
        if not (math.isfinite(resolution) and resolution > 0):
            raise LimitError(f"{what}: resolution must be a positive number, got {resolution!r}")
        if resolution < current().min_resolution_m:
            raise LimitError(
                f"{what}: resolution {resolution!r} m is below {current().min_resolution_m} m "
                f"(min_resolution_m; lower it with --limit min_resolution_m=R or "
                f"{env_name('min_resolution_m')}=R)"
            )
    cells = float(width) * float(height)
    if not cells <= current().max_grid_cells:
        raise LimitError(
            f"{what}: a grid of {_fmt(width)} x {_fmt(height)} = {_fmt(cells)} cells exceeds the "
            f"limit of {_fmt(current().max_grid_cells)} cells (max_grid_cells; "
            f"{how_to_raise('max_grid_cells')})"
        )


def _fmt(v: float) -> str:
    if isinstance(v, int) or (math.isfinite(v) and v == math.floor(v) and abs(v) < 1e16):
        return f"{int(v):,}"
    if not math.isfinite(v):
        return str(v)
    return f"{v:.4g}"
