"""World files: the built-in classroom, ground truth, and validation errors naming file/line/key."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.sim.scenarios import builtin_names, classroom, resolve_world
from augmap.sim.world import WorldObject, load_world

MINIMAL = """\
format: 1
name: tiny
room: {size: [4.0, 3.0], height: 2.5}
objects:
  - {id: t1, class: table, shape: table, pose: [2.0, 1.5, 0.0], size: [1.0, 0.6, 0.75]}
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "world.yaml"
    p.write_text(text)
    return p


def test_classroom_is_the_papers_room() -> None:
    w = classroom()
    assert "classroom" in builtin_names()
    assert w.size == (9.0, 5.5)
    classes = {o.cls for o in w.objects}
    assert {"table", "chair", "glass_partition", "box"} <= classes
    assert any(o.material == "glass" for o in w.objects)
    tables = [o for o in w.objects if o.cls == "table"]
    assert all(math.isclose(t.z_range[1], 0.75) for t in tables)
    low = next(o for o in w.objects if o.id == "box_1")
    assert low.z_range[1] < 0.2  # below the LiDAR's scan plane
    assert w.people and all(math.isclose(p.speed, 1.2) for p in w.people)
    actions = {c.action for c in w.changes}
    assert {"move", "add"} <= actions
    assert w.robot.patrol and w.robot.explore and w.hmd.path and w.edits


def test_ground_truth_marks_table_tops_and_glass_not_the_floor() -> None:
    w = classroom()
    spec = w.grid_spec(0.05)
    gt = w.ground_truth(spec)
    cell = spec.world_to_cell([[2.2, 2.1], [6.6, 4.5], [1.0, 1.0], [5.5, 0.3]])
    occ = gt.occupancy[cell[:, 1], cell[:, 0]]
    assert occ.tolist() == [100, 100, 0, 100]  # table centre, glass, open floor, low box
    # a band above the table tops leaves the tables out
    high = w.ground_truth(spec, band=(0.8, 1.3))
    c = spec.world_to_cell([[2.2, 2.1]])[0]
    assert high.occupancy[c[1], c[0]] == 0
    # footprints: a table's is its top
    cls, poly = gt.footprints["table_1"]
    assert cls == "table" and math.isclose(poly.area, 1.2 * 0.6, rel_tol=1e-6)
    assert gt.region.sum() == pytest.approx(9.0 * 5.5 / 0.05**2, rel=0.02)


def test_changes_apply_at_their_time() -> None:
    w = classroom()
    before = {o.id: o for o in w.objects_at(0.0)}
    after = {o.id: o for o in w.objects_at(1000.0)}
    assert "bag_1" not in before and "bag_1" in after
    assert "bin_1" in before and "bin_1" not in after
    assert before["chair_2"].pose != after["chair_2"].pose


def test_person_walks_at_its_speed() -> None:
    w = classroom()
    p = w.people[0]
    assert p.state(p.start - 0.1) is None
    a = p.state(p.start + 1.0)
    b = p.state(p.start + 1.5)
    assert a is not None and b is not None
    assert math.hypot(b[0] - a[0], b[1] - a[1]) == pytest.approx(0.6, abs=1e-6)
    assert math.hypot(a[2], a[3]) == pytest.approx(1.2)


def test_minimal_world_loads(tmp_path: Path) -> None:
    w = resolve_world(write(tmp_path, MINIMAL))
    assert w.name == "tiny" and len(w.walls()) == 4
    spec = GridSpec.covering(w.bounds(), 0.1, 0.2)
    gt = w.ground_truth(spec)
    assert (gt.occupancy == 100).sum() > 0


def test_mesh_object(tmp_path: Path) -> None:
    import trimesh

    trimesh.creation.box((0.5, 0.5, 1.0)).export(tmp_path / "crate.stl")
    text = MINIMAL + (
        "  - {id: crate, class: crate, shape: mesh, file: crate.stl, pose: [1, 1, 0]}\n"
    )
    w = load_world(write(tmp_path, text))
    crate = next(o for o in w.objects if o.id == "crate")
    assert crate.size == pytest.approx((0.5, 0.5, 1.0))
    assert crate.footprint().area == pytest.approx(0.25, rel=1e-6)


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        (MINIMAL.replace("size: [4.0, 3.0]", "size: [4.0, -3.0]"), ["line 3", "room.size", "-3.0"]),
        (MINIMAL.replace("shape: table", "shape: sofa"), ["line 5", "objects[0].shape", "sofa"]),
        (
            MINIMAL.replace("pose: [2.0, 1.5, 0.0]", "pose: [2.0, 1.5]"),
            ["objects[0].pose", "[2.0, 1.5]"],
        ),
        (
            MINIMAL.replace("pose: [2.0, 1.5, 0.0]", "pose: [20.0, 1.5, 0.0]"),
            ["objects[0].pose", "outside"],
        ),
        (MINIMAL.replace("id: t1, ", ""), ["objects[0].id", "missing"]),
        (
            MINIMAL + "  - {id: t1, class: box, shape: box, pose: [1, 1, 0], size: [1, 1, 1]}\n",
            ["line 6", "objects[1].id", "duplicate", "t1"],
        ),
        (MINIMAL.replace("format: 1", "format: 7"), ["line 1", "format", "7"]),
        (MINIMAL + "colour: red\n", ["colour", "unknown key"]),
        (
            MINIMAL + "changes:\n  - {time: 3, action: move, object: ghost, pose: [1, 1, 0]}\n",
            ["changes[0].object", "ghost"],
        ),
        (
            MINIMAL + "changes:\n  - {time: 3, action: explode, object: t1}\n",
            ["changes[0].action", "explode"],
        ),
        (MINIMAL + "people:\n  - {id: p, path: [[1, 1]], speed: 1.2}\n", ["people[0].path"]),
        (
            MINIMAL + "people:\n  - {id: p, path: [[1, 1], [2, 2]], speed: 0}\n",
            ["people[0].speed", "> 0"],
        ),
        (
            MINIMAL.replace("material", "x") + "  - {id: g, class: g, shape: box, pose: [1, 1, 0], "
            "size: [1, 1, 1], material: mirror}\n",
            ["objects[1].material", "mirror"],
        ),
        (MINIMAL.replace("size: [1.0, 0.6, 0.75]", "size: [1.0, 0.6, .nan]"), ["objects[0].size"]),
        (
            MINIMAL.replace(
                "room: {size: [4.0, 3.0], height: 2.5}",
                "room: {size: [4.0, 3.0], doors: [{wall: south, at: 3.9, width: 0.9}]}",
            ),
            ["room.doors[0].at", "3.9"],
        ),
        ("format: 1\nroom: [1, 2\n", ["line", "invalid YAML"]),
        ("- 1\n- 2\n", ["mapping"]),
    ],
)
def test_bad_world_files_name_file_key_and_value(
    tmp_path: Path, text: str, needles: list[str]
) -> None:
    p = write(tmp_path, text)
    with pytest.raises(InputError) as e:
        load_world(p)
    msg = str(e.value)
    assert str(p) in msg
    for n in needles:
        assert n in msg, (n, msg)


def test_missing_world_file_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        load_world(tmp_path / "nope.yaml")
    with pytest.raises(InputError, match="built-in"):
        resolve_world("atlantis")
    text = MINIMAL + "  - {id: c, class: c, shape: mesh, file: missing.obj, pose: [1, 1, 0]}\n"
    with pytest.raises(InputError, match=r"objects\[1\]\.file.*not found"):
        load_world(write(tmp_path, text))


def test_object_footprint_rotates_with_pose() -> None:
    o = WorldObject("b", "box", "box", Pose2(1.0, 2.0, math.pi / 2), (2.0, 0.5, 1.0))
    minx, miny, maxx, maxy = o.footprint().bounds
    assert (maxx - minx, maxy - miny) == pytest.approx((0.5, 2.0))
    assert np.allclose([(minx + maxx) / 2, (miny + maxy) / 2], [1.0, 2.0])


def _centre_test(spec: GridSpec, shape: object) -> np.ndarray:
    """Cells whose centres the shape contains (edges included), by testing every centre."""
    import shapely

    ix, iy = np.meshgrid(np.arange(spec.width), np.arange(spec.height))
    c = spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
    return shapely.intersects_xy(shape, c[:, 0], c[:, 1]).reshape(ix.shape)


def test_axis_aligned_boxes_rasterise_like_the_centre_test() -> None:
    """Rooms, walls and unrotated boxes take one row and one column of centres, not all."""
    from shapely.geometry import box

    from augmap.sim.world import rasterize

    rng = np.random.default_rng(3)
    for k in range(200):
        res = float(rng.choice([0.03, 0.05, 0.1, 0.25]))
        spec = GridSpec(
            res,
            int(rng.integers(5, 60)),
            int(rng.integers(5, 60)),
            (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)), 0.0),
        )
        if k % 2:  # corners exactly on cell centres: the closed edges count
            cells = np.stack([rng.integers(0, spec.width, 2), rng.integers(0, spec.height, 2)], 1)
            c = spec.cell_to_world(cells)
            b = box(c[:, 0].min(), c[:, 1].min(), c[:, 0].max() + res, c[:, 1].max() + res)
        else:
            x, y = rng.uniform(-3, 5, 2), rng.uniform(-3, 5, 2)
            b = box(x.min(), y.min(), x.max() + 0.01, y.max() + 0.01)
        grow = float(rng.choice([0.0, res / 2]))
        want = _centre_test(spec, b.buffer(grow, join_style="mitre") if grow else b)
        np.testing.assert_array_equal(rasterize(spec, [b], grow=grow), want, err_msg=str(k))


def test_a_long_room_has_its_ground_truth(tmp_path: Path) -> None:
    """A 1000 m x 3 m corridor (1.7 M cells): the room and walls without a test per cell."""
    w = load_world(write(tmp_path, MINIMAL.replace("[4.0, 3.0]", "[1000.0, 3.0]")))
    spec = w.grid_spec(0.05)
    gt = w.ground_truth(spec)
    assert gt.region.sum() == 20000 * 60  # 1000 m x 3 m at 5 cm (no centre on the outline)
    assert (gt.occupancy[gt.region] == 100).sum() > 0  # the table


def test_objects_covering_the_grid_many_times_are_refused(tmp_path: Path) -> None:
    big = "  - {id: b%d, class: box, shape: box, pose: [47, 47, 0.5], size: [90, 90, 1]}\n"
    text = MINIMAL.replace("[4.0, 3.0]", "[95.0, 95.0]") + "".join(big % i for i in range(8))
    with pytest.raises(InputError, match=r"9 objects whose footprints cover .* grid cells"):
        load_world(write(tmp_path, text))
    assert load_world(write(tmp_path, text.replace("[90, 90, 1]", "[9, 9, 1]")))


L_OFFICE = """\
format: 1
name: l_office
room:
  outline: [[0, 0], [10, 0], [10, 4], [4, 4], [4, 9], [0, 9]]
  height: 2.6
  doors:
    - {at: [2.0, 4.0], width: 0.9}
walls:
  - {id: partition, from: [0, 4], to: [4, 4]}
  - {id: glass, from: [7, 0], to: [7, 4], thickness: 0.02, material: glass}
holes:
  - {id: pit, outline: [[8, 1], [9, 1], [9, 2], [8, 2]], depth: 0.8}
vehicles:
  - {id: cart, class: cart, path: [[1, 1.5], [6, 1.5]], size: [1.2, 0.6, 1.0], speed: 0.8}
people:
  - {id: p1, path: [[1, 6], [1, 2]]}
objects:
  - {id: rack, class: rack, shape: shelf, pose: [2, 7.5, 0], size: [2.7, 1.0, 3.0],
     levels: [1.0, 2.0, 2.9]}
  - {id: duct, class: duct, shape: box, pose: [9, 3.7, 0], size: [1.5, 0.4, 0.3], z: 1.1}
run: {mapping_time: 120, patrol_speed: 0.4, robot_height: 1.2, camera_mount: [0.1, 0, 0.9]}
robot: {start: [1, 1, 0], patrol: [[1, 1], [2, 7]]}
"""


def test_l_shaped_room_with_interior_walls_doors_holes_and_vehicles(tmp_path: Path) -> None:
    from scipy import ndimage

    w = load_world(write(tmp_path, L_OFFICE))
    assert w.size == (10.0, 9.0) and w.interior().area == pytest.approx(10 * 4 + 4 * 5)
    spec = w.grid_spec(0.05)
    gt = w.ground_truth(spec)
    cell = spec.world_to_cell(
        [[7.0, 4.5], [8.5, 1.5], [2.0, 4.0], [1.0, 4.0], [7.0, 2.0], [9.0, 3.7], [2.0, 7.5]]
    )
    occ = gt.occupancy[cell[:, 1], cell[:, 0]]
    # the notch is outside; a hole is not free; the door is open, the partition beside it is
    # not; the glass wall and a duct hanging in the band are obstacles, and so is a rack bay
    # under its first beam (1.0 m)
    assert occ.tolist() == [-1, 100, 0, 100, 100, 100, 100]
    assert not gt.region[cell[0, 1], cell[0, 0]]
    # the walls close the floor plan: free floor never touches the outside
    free = gt.occupancy == 0
    lab, _ = ndimage.label(free)
    outside = lab[0, 0]
    assert outside == 0 or not (lab[gt.region] == outside).any()
    # the LiDAR does not see the glass; a downward ray over the pit hits its bottom
    from augmap.sim.sensors import Scene

    scene = Scene.build(w)
    d, _ = scene.cast(np.array([[6.0, 2.0, 0.2]]), np.array([[1.0, 0.0, 0.0]]))
    assert d[0] == pytest.approx(4.0, abs=0.05)  # the east wall at x = 10, not the glass
    d, _ = scene.cast(np.array([[8.5, 1.5, 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    assert d[0] == pytest.approx(1.8, abs=1e-6)
    d, _ = scene.cast(np.array([[5.0, 1.5, 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    assert d[0] == pytest.approx(1.0, abs=1e-6)
    # the vehicle: its own class, a row of discs covering its box
    cart = w.vehicles[0]
    assert cart.kind == "vehicle" and cart.cls == "cart" and "cart" in w.classes()
    discs = cart.discs(3.0, 1.5, 0.0)
    assert len(discs) == 2 and cart.radius >= 0.3
    box = cart.box(3.0, 1.5, 0.0)
    from shapely.geometry import Point
    from shapely.ops import unary_union

    cover = unary_union([Point(*c).buffer(cart.radius) for c in discs])
    assert cover.contains(box.buffer(-1e-6))
    assert w.run.mapping_time == 120 and w.run.robot_height == 1.2
    assert w.run.camera_mount == (0.1, 0.0, 0.9) and w.run.trials is None


def test_run_settings_reach_the_demo(tmp_path: Path) -> None:
    from augmap.sim.demo import DemoConfig, run_configs

    w = load_world(write(tmp_path, L_OFFICE))
    m, p = run_configs(w, DemoConfig())
    assert m.max_time == 120 and m.band == (0.05, 1.2) and m.camera.mount == (0.1, 0.0, 0.9)
    assert p.speed == 0.4 and p.trials == 20
    # without a mapping time, it follows the routes
    w2 = load_world(write(tmp_path, L_OFFICE.replace("mapping_time: 120, ", "")))
    long = [(x, 0.5) for x in np.linspace(0.5, 9.5, 10)] * 12  # about 200 m
    from dataclasses import replace

    w3 = replace(w2, robot=replace(w2.robot, explore=tuple(long)))
    m3, _ = run_configs(w3, DemoConfig())
    assert m3.max_time > 240


@pytest.mark.parametrize(
    ("old", "new", "needles"),
    [
        ("{at: [2.0, 4.0], width: 0.9}", "{at: [2.0, 5.0], width: 0.9}", ["doors[0].at", "wall"]),
        ("{at: [2.0, 4.0], width: 0.9}", "{wall: south, at: 2.0}", ["doors[0].at", "point"]),
        ("[4, 9], [0, 9]]", "[4, 9], [11, 9]]", ["room.outline"]),
        ("material: glass}", "material: fog}", ["walls[1].material", "fog"]),
        ("depth: 0.8}", "depth: -1}", ["holes[0].depth"]),
        ("size: [1.2, 0.6, 1.0]", "size: [1.2, 0.6]", ["vehicles[0].size"]),
        ("levels: [1.0, 2.0, 2.9]", "levels: [1.0, 4.0]", ["objects[0].levels"]),
        ("patrol_speed: 0.4", "patrol_speed: fast", ["run.patrol_speed", "fast"]),
        ("robot_height: 1.2", "robot_hieght: 1.2", ["run.robot_hieght", "unknown key"]),
        ("id: cart,", "id: p1,", ["vehicles[0].id", "duplicate"]),
        ("to: [4, 4]}", "to: [0, 4]}", ["walls[0].to", "length"]),
    ],
)
def test_bad_new_fields_name_file_key_and_value(
    tmp_path: Path, old: str, new: str, needles: list[str]
) -> None:
    assert old in L_OFFICE
    p = write(tmp_path, L_OFFICE.replace(old, new))
    with pytest.raises(InputError) as e:
        load_world(p)
    msg = str(e.value)
    assert str(p) in msg
    for n in needles:
        assert n in msg, (n, msg)


def test_edits_land_on_the_map_the_wearer_sees() -> None:
    from augmap.sim.mapping import edit_on_map

    # the SLAM map sits 0.1 m east of the world near the first pose, rotated 2 degrees at the
    # second
    pairs = [
        (Pose2(1.0, 1.0, 0.0), Pose2(1.1, 1.0, 0.0)),
        (Pose2(8.0, 1.0, 0.0), Pose2(8.0, 1.0, math.radians(2.0))),
    ]
    e = {"op": "line", "action": "occupy", "points": [[1.5, 2.0], [8.0, 3.0]], "time": 5.0}
    m = edit_on_map(e, pairs)
    assert m["points"][0] == pytest.approx([1.6, 2.0])
    a = math.radians(2.0)
    assert m["points"][1] == pytest.approx([8 - 2 * math.sin(a), 1 + 2 * math.cos(a)], abs=1e-4)
    assert m["time"] == 5.0 and e["points"][0] == [1.5, 2.0]  # the world's edit is untouched
    assert edit_on_map(e, []) is e
