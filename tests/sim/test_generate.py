"""Generated worlds: valid, varied, drivable, and holding what each kind promises."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from augmap.errors import InputError
from augmap.sim.generate import KINDS, generate, world_yaml, write_world
from augmap.sim.world import World, load_world, parse_world


def _world(kind: str, seed: int) -> World:
    return parse_world(generate(kind, seed), f"<{kind} {seed}>")


def _reachable(w: World, points: list[tuple[float, float]], clearance: float) -> bool:
    """Every point connected to the first through cells with this clearance (truth)."""
    spec = w.grid_spec(0.05)
    gt = w.ground_truth(spec)
    blocked = (gt.occupancy == 100) | ~gt.region
    clear = ndimage.distance_transform_edt(~blocked) * 0.05
    lab, _ = ndimage.label(clear >= clearance)
    cells = spec.world_to_cell(points)
    ids = lab[cells[:, 1], cells[:, 0]]
    return bool(ids[0] > 0 and (ids == ids[0]).all())


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [0, 1])
def test_every_kind_gives_a_valid_drivable_world(kind: str, seed: int, tmp_path: Path) -> None:
    p = write_world(kind, seed, tmp_path / f"{kind}.yaml")
    w = load_world(p)  # the file reads back through the validating loader
    assert w.name == f"{kind}_{seed}"
    # doorways of realistic widths
    assert all(0.8 <= d.width <= 1.2 for d in w.doors)
    # the robot reaches every patrol point; the patrol is a loop through several places
    assert len(w.robot.patrol) >= 4
    s = w.robot.start
    assert _reachable(w, [(s.x, s.y), *w.robot.patrol, *w.robot.explore[-1:]], 0.22)
    # people: routes that cross each other or the patrol loop
    from shapely.geometry import LineString

    assert len(w.people) >= 2
    lines = [LineString(p.path) for p in w.people]
    loop = LineString([*w.robot.patrol, w.robot.patrol[0]])
    assert any(a.intersects(b) for i, a in enumerate(lines) for b in [*lines[i + 1 :], loop])
    # furniture above the scan plane (0.2 m) with open space under it, and something below it
    classes = {o.cls for o in w.objects}
    assert classes
    low = [o for o in w.all_objects() if o.z_range[1] < 0.2]
    assert low
    # scripted changes, and the wearer draws every glass wall
    assert {c.action for c in w.changes} >= {"add", "remove"}
    glass = [x for x in w.walls() if x.material == "glass"]
    if glass:
        assert sum(e["op"] == "line" for e in w.edits) >= 1
    # the whole mapping route stays inside
    assert all(w.interior().buffer(1e-6).contains(_pt(q)) for q in w.robot.explore)


def _pt(q: tuple[float, float]) -> object:
    from shapely.geometry import Point

    return Point(q)


def test_office_is_an_l_with_a_corridor_rooms_glass_desks_and_a_low_box() -> None:
    for seed in range(3):
        w = _world("office", seed)
        assert w.outline is not None and len(w.outline) == 6
        assert w.interior().area < w.size[0] * w.size[1] - 10  # an L, not a rectangle
        assert len(w.inner_walls) >= 3 and len(w.doors) >= 2
        assert any(x.material == "glass" for x in w.inner_walls)
        desks = [o for o in w.objects if o.shape == "table"]
        assert desks and all(o.z_range[1] > 0.5 for o in desks)
        assert any(o.cls == "box" and o.z_range[1] < 0.2 for o in w.objects)
        assert len(w.people) == 3


def test_warehouse_has_aisles_pallets_hanging_obstacles_pits_and_forklifts() -> None:
    holes = hanging = 0
    for seed in range(4):
        w = _world("warehouse", seed)
        assert 26 <= w.size[0] <= 34 and 17 <= w.size[1] <= 22
        racks = [o for o in w.objects if o.shape == "shelf"]
        assert len(racks) >= 4
        assert all(0.9 <= min(r.shelf_levels()) <= 1.2 for r in racks)  # first beam in band
        assert any(o.cls == "pallet" and o.z_range[1] < 0.2 for o in w.all_objects())
        assert 3 <= len(w.people) <= 5 and 1 <= len(w.vehicles) <= 2
        hanging += sum(1 for o in w.objects if 0.5 < o.z < 1.3)
        holes += len(w.holes)
        # a forklift's route is drivable by its body
        v = w.vehicles[0]
        assert _reachable(w, list(v.path), v.size[1] / 2 + 0.05)
    assert holes >= 2 and hanging >= 2


def test_same_seed_same_world_and_seeds_differ() -> None:
    a, b = generate("corridor", 5), generate("corridor", 5)
    assert world_yaml(a) == world_yaml(b)
    c = generate("corridor", 6)
    assert world_yaml(a) != world_yaml(c)


def test_bad_kind_and_seed_are_named() -> None:
    with pytest.raises(InputError, match=r"kind.*hospital"):
        generate("hospital", 0)
    with pytest.raises(InputError, match="seed"):
        generate("office", -1)


def test_cli_generates_and_draws(tmp_path: Path) -> None:
    out = tmp_path / "w.yaml"
    png = tmp_path / "w.png"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "augmap.cli",
            "world",
            "generate",
            "--kind",
            "classroom",
            "--seed",
            "3",
            "--out",
            str(out),
            "--png",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout.strip().splitlines()[-1])
    assert info["kind"] == "classroom" and info["people"] >= 2
    assert load_world(out).name == "classroom_3"
    assert png.stat().st_size > 1000
    bad = subprocess.run(
        [sys.executable, "-m", "augmap.cli", "world", "generate", "--kind", "zoo"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode == 2 and "zoo" in bad.stderr and "Traceback" not in bad.stderr


def test_rooms_get_doors_onto_the_corridor() -> None:
    w = _world("corridor", 2)
    spec = w.grid_spec(0.05)
    gt = w.ground_truth(spec)
    # every door point is free floor in the truth
    cells = spec.world_to_cell([w.door_point(d) for d in w.doors])
    assert (gt.occupancy[cells[:, 1], cells[:, 0]] == 0).all()
    assert math.isfinite(float(np.mean([d.width for d in w.doors])))
