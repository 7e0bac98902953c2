"""GridSpec: world <-> cell, contains, window, grow."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.grid.spec import GridSpec, Window, embed

specs = st.builds(
    GridSpec,
    st.sampled_from([0.05, 0.1, 0.25, 1.0]),
    st.integers(1, 300),
    st.integers(1, 300),
    st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-math.pi, math.pi)),
)


@given(specs, st.data())
def test_cell_world_round_trip(spec: GridSpec, data: st.DataObject) -> None:
    ix = data.draw(st.integers(0, spec.width - 1))
    iy = data.draw(st.integers(0, spec.height - 1))
    centre = spec.cell_to_world([[ix, iy]])
    np.testing.assert_array_equal(spec.world_to_cell(centre), [[ix, iy]])
    assert spec.contains([[ix, iy]])[0]


@given(specs, st.floats(0.01, 0.99), st.floats(0.01, 0.99))
def test_world_to_cell_of_points_inside_a_cell(spec: GridSpec, fx: float, fy: float) -> None:
    g = np.array([[3 + fx, 2 + fy]])
    w = spec.grid_to_world(g)
    np.testing.assert_array_equal(spec.world_to_cell(w), [[3, 2]])
    np.testing.assert_allclose(spec.world_to_grid(w), g, atol=1e-9)


def test_origin_is_outer_corner_and_centres_at_half_cell() -> None:
    spec = GridSpec(0.5, 10, 4, (-2.0, 1.0, 0.0))
    np.testing.assert_allclose(spec.cell_to_world([[0, 0], [9, 3]]), [[-1.75, 1.25], [2.75, 2.75]])
    np.testing.assert_array_equal(
        spec.world_to_cell([[-2.0, 1.0], [-2.01, 1.0]]), [[0, 0], [-1, 0]]
    )
    assert list(spec.contains([[-1, 0], [0, 0], [10, 0], [9, 3], [9, 4]])) == [
        False,
        True,
        False,
        True,
        False,
    ]
    assert spec.bbox() == (-2.0, 1.0, 3.0, 3.0)
    assert spec.shape == (4, 10)


def test_rotated_origin() -> None:
    spec = GridSpec(1.0, 4, 4, (0.0, 0.0, math.pi / 2))
    # grid +x points along world +y
    np.testing.assert_allclose(spec.cell_to_world([[0, 0]]), [[-0.5, 0.5]], atol=1e-12)
    np.testing.assert_array_equal(spec.world_to_cell([[-0.5, 3.5]]), [[3, 0]])


def test_window_clips_and_slices() -> None:
    spec = GridSpec(0.1, 100, 50, (0.0, 0.0, 0.0))
    w = spec.window((0.25, 0.35, 0.55, 0.45))
    assert (w.ix0, w.iy0, w.ix1, w.iy1) == (2, 3, 6, 5)
    arr = np.zeros(spec.shape)
    arr[w.slices] = 1
    assert arr.sum() == 8
    w2 = spec.window((-5.0, -5.0, 100.0, 100.0))
    assert w2 == spec.full_window()
    assert spec.window((20.0, 20.0, 30.0, 30.0)).empty
    assert Window(0, 0, 2, 2).union(Window(5, 5, 6, 7)) == Window(0, 0, 6, 7)


windows = st.builds(
    Window, st.integers(-5, 15), st.integers(-5, 15), st.integers(-5, 15), st.integers(-5, 15)
)


def _cells(w: Window) -> set[tuple[int, int]]:
    return {(x, y) for x in range(w.ix0, w.ix1) for y in range(w.iy0, w.iy1)}


@given(windows, windows)
def test_window_intersect_and_overlaps_are_the_common_cells(a: Window, b: Window) -> None:
    common = _cells(a) & _cells(b)
    i = a.intersect(b)
    assert _cells(i) == common
    assert i.empty == (not common)
    if i.empty:
        assert i == Window(0, 0, 0, 0)
    assert a.overlaps(b) == b.overlaps(a) == bool(common)


@given(windows, st.integers(0, 6))
def test_window_grow_within_bounds(a: Window, n: int) -> None:
    bounds = Window(0, 0, 10, 8)
    g = a.grow(n)
    assert (g.ix0, g.iy0, g.ix1, g.iy1) == (a.ix0 - n, a.iy0 - n, a.ix1 + n, a.iy1 + n)
    assert _cells(a.grow(n, bounds)) == _cells(g) & _cells(bounds)
    assert Window(3, 3, 5, 4).grow(2, bounds) == Window(1, 1, 7, 6)
    assert Window(0, 7, 1, 8).grow(3, bounds) == Window(0, 4, 4, 8)


@given(specs, st.tuples(st.floats(-80, 80), st.floats(-80, 80)), st.floats(0, 20), st.floats(0, 20))
def test_grow_contains_old_and_new(
    spec: GridSpec, corner: tuple[float, float], w: float, h: float
) -> None:
    bbox = (corner[0], corner[1], corner[0] + w, corner[1] + h)
    new, (dx, dy) = spec.grow(bbox)
    assert new.resolution == spec.resolution and new.origin[2] == spec.origin[2]
    assert dx >= 0 and dy >= 0
    assert new.width >= spec.width + dx and new.height >= spec.height + dy
    # old cells map to the same world positions
    cells = np.array([[0, 0], [spec.width - 1, spec.height - 1]])
    np.testing.assert_allclose(
        spec.cell_to_world(cells), new.cell_to_world(cells + np.array([dx, dy])), atol=1e-6
    )
    # bbox corners now inside
    pts = np.array([[bbox[0], bbox[1]], [bbox[2], bbox[3]], [bbox[0], bbox[3]], [bbox[2], bbox[1]]])
    assert new.contains_world(pts).all()


def test_grow_and_embed_keep_data() -> None:
    spec = GridSpec(1.0, 3, 2, (0.0, 0.0, 0.0))
    new, off = spec.grow((-2.5, -1.0, 1.0, 1.0))
    assert off == (3, 2)  # a bbox edge on a cell edge gets one cell of margin
    assert new.origin == (-3.0, -2.0, 0.0)
    src = np.arange(6, dtype=np.int8).reshape(2, 3)
    out = embed(src, off, new.shape, -1)
    assert out[2, 3] == 0 and out[3, 5] == 5 and out[0, 0] == -1


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"resolution": 0.0, "width": 1, "height": 1}, "resolution"),
        ({"resolution": -1.0, "width": 1, "height": 1}, "resolution"),
        ({"resolution": float("nan"), "width": 1, "height": 1}, "resolution"),
        ({"resolution": 0.1, "width": -1, "height": 1}, "width"),
        ({"resolution": 0.1, "width": 1, "height": 1, "origin": (0.0, 0.0)}, "origin"),
        (
            {"resolution": 0.1, "width": 1, "height": 1, "origin": (0.0, float("inf"), 0.0)},
            "origin",
        ),
    ],
)
def test_bad_specs_are_refused(kwargs: dict[str, object], needle: str) -> None:
    with pytest.raises(InputError, match=needle):
        GridSpec(**kwargs)  # type: ignore[arg-type]


def test_dict_round_trip_and_covering() -> None:
    spec = GridSpec(0.05, 7, 9, (1.0, -2.0, 0.3), "odom")
    assert GridSpec.from_dict(spec.to_dict()) == spec
    c = GridSpec.covering((0.0, 0.0, 1.0, 0.5), 0.1, margin=0.1)
    assert (c.width, c.height) == (12, 7)
    assert c.origin[:2] == pytest.approx((-0.1, -0.1))
