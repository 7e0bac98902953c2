"""Submap insertion: the cells one scan updates are the grid's own ray traversal."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.geometry import Pose2
from augmap.grid.raytrace import trace_cells
from augmap.slam.submaps import Submap


@settings(max_examples=40, deadline=None)
@given(st.floats(0.3, 3.5), st.floats(-np.pi, np.pi), st.floats(0.3, 3.5), st.floats(-np.pi, np.pi))
def test_one_scan_updates_the_traced_cells(
    r_hit: float, a_hit: float, r_free: float, a_free: float
) -> None:
    sm = Submap(0, Pose2(0.0, 0.0, 0.0), 0.05)
    hit = np.array([[r_hit * np.cos(a_hit), r_hit * np.sin(a_hit)]])
    free = np.array([[r_free * np.cos(a_free), r_free * np.sin(a_free)]])
    sm.insert(Pose2(0.013, -0.021, 0.0), hit, free, (0.0, 0.0), scan_id=1)
    ox, oy = sm.origin
    res = sm.resolution
    h, w = sm.grid.shape

    def cells(p: np.ndarray) -> set[tuple[int, int]]:
        x0, y0 = (0.013 - ox) / res, (-0.021 - oy) / res
        c = trace_cells(x0, y0, (p[0] - ox) / res, (p[1] - oy) / res, w, h)
        return {(int(x), int(y)) for x, y in c}

    hit_cell = (
        int(np.floor((hit[0, 0] + 0.013 - ox) / res)),
        int(np.floor((hit[0, 1] - 0.021 - oy) / res)),
    )
    shifted_hit = hit[0] + (0.013, -0.021)
    shifted_free = free[0] + (0.013, -0.021)
    expect_miss = (cells(shifted_hit) - {hit_cell}) | cells(shifted_free)
    p = sm.params
    got_hit = {
        (int(x), int(y)) for y, x in zip(*np.nonzero(np.isclose(sm.grid, p.p_hit)), strict=True)
    }
    got_miss = {
        (int(x), int(y)) for y, x in zip(*np.nonzero(np.isclose(sm.grid, p.p_miss)), strict=True)
    }
    assert got_hit == {hit_cell}
    assert got_miss == expect_miss - {hit_cell}  # a hit wins over a miss in the same scan
