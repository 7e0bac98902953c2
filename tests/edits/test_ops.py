"""Edit values: rasterisation against independent references, JSON validation, schema, gaze."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as MplPath

from augmap.edits.ops import (
    SCHEMA_PATH,
    Action,
    CellsEdit,
    CircleEdit,
    LineEdit,
    PolygonEdit,
    RectangleEdit,
    StrokeEdit,
    check_inside,
    edits_json_schema,
    gaze_cell,
    load_edits_file,
    parse_edits,
)
from augmap.errors import InputError
from augmap.grid.raytrace import trace_cells
from augmap.grid.spec import GridSpec


def full_mask(edit: object, spec: GridSpec) -> np.ndarray:
    win, mask = edit.rasterize(spec)  # type: ignore[attr-defined]
    out = np.zeros(spec.shape, dtype=bool)
    if not win.empty:
        out[win.slices] = mask
    return out


def centres(spec: GridSpec) -> np.ndarray:
    iy, ix = np.mgrid[0 : spec.height, 0 : spec.width]
    return spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))


def star_polygon(seed: int, cx: float, cy: float, r: float, n: int) -> list[tuple[float, float]]:
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(0.2 * r, r, n)
    return [(cx + a * math.cos(t), cy + a * math.sin(t)) for a, t in zip(rad, ang, strict=True)]


SPECS = [
    GridSpec(0.05, 80, 60, (-1.0, -0.5, 0.0)),
    GridSpec(0.1, 50, 50, (-2.0, -2.0, 0.4)),  # rotated map frame
]


@given(
    st.integers(0, 2**31 - 1),
    st.floats(-1.5, 4.5),
    st.floats(-1.0, 3.5),
    st.floats(0.05, 2.5),
    st.integers(3, 12),
    st.sampled_from(SPECS),
)
@settings(max_examples=80, deadline=None)
def test_polygon_raster_equals_point_in_polygon_reference(
    seed: int, cx: float, cy: float, r: float, n: int, spec: GridSpec
) -> None:
    pts = star_polygon(seed, cx, cy, r, n)
    got = full_mask(PolygonEdit(Action.OCCUPY, tuple(pts)), spec)
    c = centres(spec)
    ref = MplPath(np.asarray([*pts, pts[0]]), closed=True).contains_points(c).reshape(spec.shape)
    # cells whose centre lies (numerically) on the boundary may go either way
    ring = shapely.LinearRing(pts)
    dist = shapely.distance(shapely.points(c), ring).reshape(spec.shape)
    sure = dist > 1e-7
    np.testing.assert_array_equal(got[sure], ref[sure])


def test_rectangle_and_circle_cells_by_centre() -> None:
    spec = GridSpec(0.1, 40, 30)
    rect = full_mask(RectangleEdit(Action.OCCUPY, (2.02, 1.01), (0.49, 0.26)), spec)
    c = centres(spec).reshape(spec.height, spec.width, 2)
    ref = (c[..., 0] >= 0.49) & (c[..., 0] < 2.02) & (c[..., 1] >= 0.26) & (c[..., 1] < 1.01)
    np.testing.assert_array_equal(rect, ref)
    circ = full_mask(CircleEdit(Action.FREE, (1.93, 1.07), 0.61), spec)
    ref_c = np.hypot(c[..., 0] - 1.93, c[..., 1] - 1.07) <= 0.61
    np.testing.assert_array_equal(circ, ref_c)


@given(
    st.lists(st.tuples(st.floats(-0.5, 4.5), st.floats(-0.5, 3.5)), min_size=1, max_size=5),
    st.floats(0.0, 0.6),
)
@settings(max_examples=60, deadline=None)
def test_stroke_covers_brush_and_centre_line(pts: list[tuple[float, float]], width: float) -> None:
    spec = GridSpec(0.1, 40, 30)
    edit = StrokeEdit(Action.OCCUPY, tuple(pts), width)
    got = full_mask(edit, spec)
    c = centres(spec)
    ref = [p for i, p in enumerate(pts) if i == 0 or p != pts[i - 1]]
    line = shapely.LineString(ref) if len(ref) > 1 else shapely.Point(ref[0])
    with np.errstate(divide="ignore", invalid="ignore"):  # GEOS on nearly coincident points
        d = shapely.distance(shapely.points(c), line).reshape(spec.shape)
    assert got[d < width / 2 - 1e-9].all()  # the brush
    # every cell the centre line passes through
    for a, b in itertools.pairwise(pts):
        g = spec.world_to_grid([a, b])
        cells = trace_cells(g[0, 0], g[0, 1], g[1, 0], g[1, 1], spec.width, spec.height)
        # a segment that only grazes the map's edge from outside touches no cell of its bbox
        win = spec.window(edit.bbox())
        inside = (
            (cells[:, 0] >= win.ix0)
            & (cells[:, 0] < win.ix1)
            & (cells[:, 1] >= win.iy0)
            & (cells[:, 1] < win.iy1)
        )
        cells = cells[inside]
        assert got[cells[:, 1], cells[:, 0]].all()
    # nothing beyond the brush but the traversed cells (which lie within a cell diagonal)
    assert not got[d > max(width / 2, spec.resolution * math.sqrt(2) / 2) + 1e-9].any()


def test_zero_width_wall_is_connected() -> None:
    spec = GridSpec(0.05, 100, 100)
    m = full_mask(LineEdit(Action.OCCUPY, (0.12, 0.31), (4.71, 3.93), 0.0), spec)
    _iy, ix = np.nonzero(m)
    # 4-connected chain from one end to the other: each row/column step is covered
    assert m[int(0.31 / 0.05), int(0.12 / 0.05)] and m[int(3.93 / 0.05), int(4.71 / 0.05)]
    assert len(ix) >= (4.71 - 0.12) / 0.05 + (3.93 - 0.31) / 0.05 - 2


def test_cells_edit_and_clipping() -> None:
    spec = GridSpec(0.1, 10, 10)
    m = full_mask(CellsEdit(Action.OCCUPY, ((0.05, 0.05), (0.95, 0.55), (5.0, 5.0))), spec)
    assert m.sum() == 2 and m[0, 0] and m[5, 9]
    part = PolygonEdit(Action.OCCUPY, ((-1.0, -1.0), (0.5, -1.0), (0.5, 0.5), (-1.0, 0.5)))
    win = check_inside(part, spec)
    assert (win.ix0, win.iy0, win.ix1, win.iy1) == (0, 0, 6, 6)
    assert full_mask(part, spec).sum() == 25
    outside = CircleEdit(Action.OCCUPY, (5.0, 5.0), 0.5)
    with pytest.raises(InputError, match=r"edits\[4\]: the circle edit covers no cell of the map"):
        check_inside(outside, spec, "edits[4]")


def test_parse_valid_edits_round_trip() -> None:
    doc = {
        "edits": [
            {
                "op": "polygon",
                "action": "occupy",
                "points": [[0, 0], [1, 0], [1, 1]],
                "author": "ann",
            },
            {"op": "stroke", "action": "free", "points": [[0, 0], [2, 0]], "width": 0.3},
            {"op": "line", "action": "occupy", "points": [[0, 0], [2, 2]], "thickness": 0.1},
            {"op": "rectangle", "action": "keepout", "points": [[0, 0], [1, 2]]},
            {"op": "circle", "action": "clear", "center": [1, 1], "radius": 0.5},
            {"op": "cells", "action": "unknown", "points": [[0.5, 0.5]]},
        ]
    }
    parsed = parse_edits(doc)
    assert [p.edit.op for p in parsed] == [
        "polygon",
        "stroke",
        "line",
        "rectangle",
        "circle",
        "cells",
    ]
    assert parsed[0].author == "ann" and parsed[1].author is None
    again = parse_edits({"edits": [p.edit.to_json() for p in parsed]})
    assert [p.edit for p in again] == [p.edit for p in parsed]


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            {"op": "polygon", "action": "occupy", "points": [[0, 0], [1, float("nan")], [1, 1]]},
            r"edits\[1\]: field 'points\.1\.1': Input should be a finite number",
        ),
        (
            {"op": "circle", "action": "occupy", "center": [float("inf"), 0], "radius": 1},
            r"edits\[1\]: field 'center\.0'",
        ),
        (
            {"op": "polygon", "action": "occupy", "points": [[0, 0], [1, 1]]},
            r"edits\[1\]: field 'points': List should have at least 3 items",
        ),
        (
            {"op": "line", "action": "occupy", "points": [[0, 0], [1, 1], [2, 2]]},
            r"edits\[1\]: field 'points'",
        ),
        (
            {"op": "circle", "action": "occupy", "center": [0, 0], "radius": 0},
            r"edits\[1\]: field 'radius': Input should be greater than 0",
        ),
        (
            {"op": "stroke", "action": "occupy", "points": [[0, 0]], "width": -1},
            r"edits\[1\]: field 'width'",
        ),
        (
            {"op": "polygon", "action": "paint", "points": [[0, 0], [1, 0], [1, 1]]},
            r"edits\[1\]: field 'action'",
        ),
        ({"op": "hexagon", "action": "occupy"}, r"edits\[1\]: .*'op'|edits\[1\]: .*hexagon"),
        (
            {"op": "polygon", "action": "occupy", "pionts": [[0, 0]]},
            r"edits\[1\]: field 'pionts': Extra inputs are not permitted",
        ),
        ({"action": "occupy", "points": [[0, 0]]}, r"edits\[1\]"),
        ("polygon", r"edits\[1\]"),
    ],
)
def test_bad_edits_name_index_and_field(edit: object, match: str) -> None:
    good = {"op": "cells", "action": "occupy", "points": [[0, 0]]}
    with pytest.raises(InputError, match=match):
        parse_edits({"edits": [good, edit]})


def test_bad_documents(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="missing key 'edits'"):
        parse_edits({"edit": []})
    with pytest.raises(InputError, match="unknown key"):
        parse_edits({"edits": [], "extra": 1})
    with pytest.raises(InputError, match="must be a list"):
        parse_edits({"edits": {"op": "cells"}})
    bad = tmp_path / "EDITS.json"
    bad.write_text('{"edits": [\n  {"op": "cells",\n')
    with pytest.raises(InputError, match=r"EDITS\.json: not valid JSON: line 3"):
        load_edits_file(bad)
    bad.write_text(
        '{"edits": [{"op": "circle", "action": "occupy", "center": [0, NaN], "radius": 1}]}'
    )
    with pytest.raises(InputError, match=r"EDITS\.json: edits\[0\]: field 'center\.1'"):
        load_edits_file(bad)
    with pytest.raises(InputError, match="cannot read"):
        load_edits_file(tmp_path / "missing.json")


def test_published_schema_is_up_to_date() -> None:
    on_disk = json.loads(SCHEMA_PATH.read_text())
    assert on_disk == edits_json_schema(), (
        "src/augmap/schemas/edits.schema.json is stale: regenerate it with "
        "`.venv/bin/python -c 'from augmap.edits.ops import write_schema; write_schema()'`"
    )
    ops = {ref.split("/")[-1] for ref in json.dumps(on_disk["$defs"]).split('"') if "Model" in ref}
    assert {"PolygonModel", "CircleModel", "LineModel"} <= ops


def test_gaze_selects_the_floor_cell() -> None:
    spec = GridSpec(0.1, 100, 100, (-5.0, -5.0, 0.0))
    hit = gaze_cell((0.0, 0.0, 1.6), (1.0, 0.5, -1.6), spec)
    assert hit is not None and hit.inside
    assert hit.point == pytest.approx((1.0, 0.5))
    assert hit.cell == (60, 55)
    assert hit.distance == pytest.approx(math.sqrt(1 + 0.25 + 1.6**2))
    assert gaze_cell((0, 0, 1.6), (1, 0, 0.1), spec) is None  # looking up
    assert gaze_cell((0, 0, 1.6), (1, 0, -0.01), spec, max_range=20) is None  # too far
    far = gaze_cell((0, 0, 1.6), (1, 0, -0.2), spec)
    assert far is not None and not far.inside
    with pytest.raises(InputError, match="finite"):
        gaze_cell((0, 0, float("nan")), (1, 0, -1), spec)
    with pytest.raises(InputError, match="zero"):
        gaze_cell((0, 0, 1), (0, 0, 0), spec)
