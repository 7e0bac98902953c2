"""Pictures of worlds: the ground truth with routes, agents and changes (PNG through
:class:`augmap.grid.render.MapPicture`, which adds the axes, scale bar and legend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from augmap.grid.render import OCCUPANCY_LEGEND, MapPicture, layer_rgb

RGB = tuple[int, int, int]

COLOURS: dict[str, RGB] = {
    "explore": (120, 120, 255),
    "patrol": (0, 60, 200),
    "wearer": (0, 170, 80),
    "person": (230, 0, 60),
    "vehicle": (255, 140, 0),
    "glass": (0, 190, 220),
    "hole": (140, 0, 140),
    "change": (0, 150, 0),
    "robot": (0, 170, 0),
    "plan": (0, 110, 255),
}


def world_picture(world: Any, path: str | Path, resolution: float = 0.05) -> Path:
    """The world's ground truth with its routes, people, vehicles, holes, glass and changes."""
    spec = world.grid_spec(resolution, margin=0.3)
    gt = world.ground_truth(spec)
    longest = max(spec.width, spec.height)
    pic = MapPicture(
        spec,
        layer_rgb(gt.occupancy),
        scale=max(1, min(8, 1400 // longest)),
        legend=OCCUPANCY_LEGEND,
    )
    for w in world.walls():
        if w.material == "glass":
            pic.path(np.array([w.start, w.end]), COLOURS["glass"], 3, label="glass")
    for h in world.holes:
        pic.polygon(
            np.asarray(h.outline),
            outline=COLOURS["hole"],
            fill=COLOURS["hole"],
            label="hole in the floor",
        )
    for o in world.objects:
        if o.material == "glass":
            fp = o.footprint()
            if not fp.is_empty and fp.geom_type == "Polygon":
                pic.polygon(np.asarray(fp.exterior.coords), outline=COLOURS["glass"], label="glass")
    if world.robot.explore:
        s = world.robot.start
        pic.path(
            np.array([[s.x, s.y], *world.robot.explore]),
            COLOURS["explore"],
            1,
            label="exploration route",
        )
    if world.hmd.path:
        pic.path(np.asarray(world.hmd.path), COLOURS["wearer"], 1, label="wearer's walk")
    if world.robot.patrol:
        loop = np.array([*world.robot.patrol, world.robot.patrol[0]])
        pic.path(loop, COLOURS["patrol"], 3, label="patrol loop (way points)")
        for p in world.robot.patrol:
            pic.point(p, COLOURS["patrol"], 4)
    for p in world.people:
        pic.path(np.asarray(p.path), COLOURS["person"], 2, label="pedestrian routes")
        pic.point(p.path[0], COLOURS["person"], 4)
    for v in world.vehicles:
        pic.path(np.asarray(v.path), COLOURS["vehicle"], 4, label="vehicle routes")
    for c in world.changes:
        obj = c.obj if c.action == "add" else None
        xy = (obj.pose.x, obj.pose.y) if obj is not None else None
        if c.action == "move" and c.pose is not None:
            xy = (c.pose.x, c.pose.y)
        if xy is None:
            o = world.object(c.object_id)
            xy = (o.pose.x, o.pose.y)
        pic.point(xy, COLOURS["change"], 5, label="scripted change")
        pic.text(xy, f"{c.action} {c.object_id} @{c.time:.0f}s", COLOURS["change"])
    pic.title(f"{world.name}: {world.size[0]:.1f} m x {world.size[1]:.1f} m")
    return pic.save(path)
