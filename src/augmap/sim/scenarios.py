"""Built-in worlds: the 9 m x 5.5 m classroom of both papers (``worlds/classroom.yaml``).

A world argument is a built-in name or a path to a world file (format in :mod:`augmap.sim.world`).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from augmap.errors import InputError
from augmap.sim.world import World, load_world


def builtin_names() -> tuple[str, ...]:
    """Names of the worlds shipped with augmap."""
    folder = resources.files("augmap.sim") / "worlds"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml")))


def builtin_path(name: str) -> Path:
    """The YAML file of a built-in world."""
    if name not in builtin_names():
        known = ", ".join(builtin_names())
        raise InputError(f"no built-in world named {name!r} (built in: {known})")
    return Path(str(resources.files("augmap.sim") / "worlds" / f"{name}.yaml"))


def classroom() -> World:
    """The built-in classroom."""
    return load_world(builtin_path("classroom"))


def resolve_world(arg: str | Path) -> World:
    """A world from a built-in name (``classroom``) or a world file path."""
    s = str(arg)
    if s in builtin_names():
        return load_world(builtin_path(s))
    p = Path(s)
    if p.suffix.lower() in (".yaml", ".yml") or p.exists():
        return load_world(p)
    known = ", ".join(builtin_names())
    raise InputError(f"--world: not a built-in world ({known}) nor a file: {s!r}")
