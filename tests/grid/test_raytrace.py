"""Exact ray traversal against a slow reference, and log-odds beam updates."""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from augmap.grid.occupancy import LogOddsParams, OccupancyLayer, logodds_to_trinary
from augmap.grid.raytrace import trace_cells
from augmap.grid.spec import GridSpec

W, H = 24, 17


def reference_cells(
    x0: float, y0: float, x1: float, y1: float, w: int, h: int
) -> set[tuple[int, int]]:
    """Cells whose open interior the segment meets: Liang-Barsky per cell, the slow way."""
    out = set()
    dx, dy = x1 - x0, y1 - y0
    for ix in range(w):
        for iy in range(h):
            t0, t1 = 0.0, 1.0
            ok = True
            for p, q in ((-dx, x0 - ix), (dx, ix + 1 - x0), (-dy, y0 - iy), (dy, iy + 1 - y0)):
                if p == 0:
                    if q <= 0:
                        ok = False
                        break
                else:
                    r = q / p
                    if p < 0:
                        t0 = max(t0, r)
                    else:
                        t1 = min(t1, r)
            if ok and t1 - t0 > 1e-9:
                out.add((ix, iy))
    return out


def _coord(lo: int, hi: int) -> st.SearchStrategy[float]:
    # off-lattice values: an integer part plus a fraction away from the cell edges
    return st.builds(lambda i, f: i + f, st.integers(lo, hi), st.floats(0.001, 0.999))


coords_x = _coord(-5, W + 5)
coords_y = _coord(-5, H + 5)


@settings(max_examples=300, deadline=None)
@given(coords_x, coords_y, coords_x, coords_y)
def test_traversal_equals_reference(x0: float, y0: float, x1: float, y1: float) -> None:
    assume(math.hypot(x1 - x0, y1 - y0) > 1e-3)
    cells = trace_cells(x0, y0, x1, y1, W, H)
    got = [tuple(c) for c in cells.tolist()]
    ref = reference_cells(x0, y0, x1, y1, W, H)
    assert len(got) == len(set(got)), "a cell was visited twice"
    assert set(got) == ref
    # consecutive cells are neighbours (diagonal only through an exact lattice corner)
    for a, b in itertools.pairwise(got):
        assert max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1


def test_traversal_order_and_axis_aligned() -> None:
    cells = trace_cells(0.5, 0.5, 4.5, 0.5, W, H)
    assert cells.tolist() == [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]
    cells = trace_cells(3.5, 5.5, 3.5, 1.5, W, H)
    assert cells.tolist() == [[3, 5], [3, 4], [3, 3], [3, 2], [3, 1]]
    assert trace_cells(1.5, 1.5, 3.5, 3.5, W, H).tolist() == [[1, 1], [2, 2], [3, 3]]
    assert trace_cells(-3.0, -3.0, -1.0, -2.0, W, H).shape == (0, 2)


def test_beam_update_marks_end_and_clears_path() -> None:
    spec = GridSpec(0.1, 50, 50, (0.0, 0.0, 0.0))
    layer = OccupancyLayer(spec)
    layer.update_beams([0.55, 0.55], [[3.05, 0.55]], [True])
    tri = layer.to_trinary()
    p = layer.params
    assert layer.logodds[5, 30] == np.float32(p.l_occ)
    np.testing.assert_allclose(layer.logodds[5, 5:30], p.l_free, rtol=1e-6)
    assert layer.logodds[5, 31] == 0.0 and layer.logodds[6, 10] == 0.0
    assert tri[5, 30] == -1 or tri[5, 30] == 100
    for _ in range(5):
        layer.update_beams([0.55, 0.55], [[3.05, 0.55]], [True])
    tri = layer.to_trinary()
    assert tri[5, 30] == 100 and (tri[5, 5:30] == 0).all() and tri[5, 31] == -1


def test_max_range_beams_clear_but_do_not_mark() -> None:
    spec = GridSpec(0.1, 50, 50)
    layer = OccupancyLayer(spec)
    r = np.array([2.0, 12.0, np.inf, np.nan, 0.01], dtype=np.float32)
    angles = np.array([0.0, math.pi / 2, math.pi / 4, 0.3, 0.6])
    for _ in range(6):
        layer.update_scan((0.05, 0.05), 0.0, r, angles, range_max=4.0, range_min=0.05)
    tri = layer.to_trinary()
    assert tri[0, 20] == 100  # the real hit at 2 m
    assert (layer.logodds[:, 0] <= 0).all()  # the 12 m (>= max range) beam only clears
    assert tri[39, 0] == 0 and tri[41, 0] == -1  # clipped to range_max = 4 m
    diag = [tri[i, i] for i in range(1, 28)]  # inf ranges clear up to range_max (~2.83 m)
    assert all(v == 0 for v in diag)
    assert not (layer.logodds > 0).sum() > 1  # nothing but the single hit cell marked


def test_clamping_and_conversions() -> None:
    spec = GridSpec(0.1, 10, 10)
    params = LogOddsParams()
    layer = OccupancyLayer(spec, params)
    for _ in range(100):
        layer.update_beams([0.05, 0.05], [[0.75, 0.05]], [True])
    assert np.isclose(layer.logodds.max(), params.l_max)
    assert np.isclose(layer.logodds.min(), params.l_min)
    i8 = layer.to_int8()
    assert i8[0, 7] == round(params.p_max * 100) and i8[0, 3] == round(params.p_min * 100)
    assert i8[5, 5] == -1
    back = OccupancyLayer.from_int8(spec, i8)
    np.testing.assert_array_equal(back.to_int8(), i8)
    np.testing.assert_array_equal(logodds_to_trinary(back.logodds), layer.to_trinary())


def test_nan_beams_are_dropped() -> None:
    layer = OccupancyLayer(GridSpec(0.1, 10, 10))
    n = layer.update_beams([0.05, 0.05], [[np.nan, 0.5], [0.5, np.inf]], [True, True])
    assert n == 0 and not layer.logodds.any()
