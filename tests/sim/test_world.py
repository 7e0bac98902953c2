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
