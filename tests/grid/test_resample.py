"""grid.resample: exact shifts (grid.spec.embed) on a shared lattice, max-keeping resampling
otherwise."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from augmap.grid.resample import lattice_offset, rehome_layer, resample
from augmap.grid.spec import GridSpec, embed


def test_lattice_offset_shared_and_not() -> None:
    old = GridSpec(0.1, 10, 10, (1.0, 2.0, 0.0))
    assert lattice_offset(old, GridSpec(0.1, 20, 20, (0.5, 1.7, 0.0))) == (5, 3)
    assert lattice_offset(old, GridSpec(0.1, 20, 20, (0.55, 1.7, 0.0))) is None  # half a cell
    assert lattice_offset(old, GridSpec(0.05, 20, 20, (1.0, 2.0, 0.0))) is None  # resolution
    assert lattice_offset(old, GridSpec(0.1, 20, 20, (1.0, 2.0, 0.1))) is None  # yaw


@given(
    arrays(
        np.int8, st.tuples(st.integers(1, 12), st.integers(1, 12)), elements=st.integers(-1, 100)
    ),
    st.integers(-15, 15),
    st.integers(-15, 15),
    st.tuples(st.integers(1, 14), st.integers(1, 14)),
)
def test_embed_moves_every_cell_and_crops(
    src: np.ndarray, dx: int, dy: int, shape: tuple[int, int]
) -> None:
    out = embed(src, (dx, dy), shape, -1)
    assert out.shape == shape and out.dtype == src.dtype
    seen = np.zeros(shape, dtype=bool)
    for iy in range(src.shape[0]):
        for ix in range(src.shape[1]):
            ny, nx = iy + dy, ix + dx
            if 0 <= ny < shape[0] and 0 <= nx < shape[1]:
                assert out[ny, nx] == src[iy, ix]
                seen[ny, nx] = True
    assert (out[~seen] == -1).all()


def test_rehome_on_shared_lattice_is_exact_and_a_copy() -> None:
    old = GridSpec(0.05, 4, 3, (0.0, 0.0, 0.0))
    new = GridSpec(0.05, 6, 5, (-0.1, -0.05, 0.0))  # two cells left, one down
    src = np.arange(12, dtype=np.int8).reshape(3, 4)
    out = rehome_layer(src, old, new, -1)
    np.testing.assert_array_equal(out[1:4, 2:6], src)
    assert (out[0] == -1).all() and (out[:, :2] == -1).all()
    same = rehome_layer(src, old, old, -1)
    same[0, 0] = 99
    assert src[0, 0] == 0


@settings(max_examples=60)
@given(arrays(np.int8, (8, 10), elements=st.sampled_from([-1, 0, 30, 100])))
def test_halving_resolution_keeps_the_maximum_of_each_block(src: np.ndarray) -> None:
    """On a grid twice as coarse (aligned), each cell is the max of its 2x2 block: unknown
    (-1) < free < occupied, so an obstacle in any quarter survives."""
    old = GridSpec(0.05, 10, 8, (0.0, 0.0, 0.0))
    new = GridSpec(0.1, 5, 4, (0.0, 0.0, 0.0))
    out = resample(src, old, new, -1)
    blocks = src.reshape(4, 2, 5, 2).max(axis=(1, 3))
    np.testing.assert_array_equal(out, blocks)


def test_thin_obstacle_off_the_centre_survives_a_coarser_grid() -> None:
    old = GridSpec(0.05, 4, 4, (0.0, 0.0, 0.0))
    new = GridSpec(0.2, 1, 1, (0.0, 0.0, 0.0))
    src = np.zeros((4, 4), dtype=np.int8)
    src[0, 3] = 100  # a corner cell, far from the coarse cell's centre
    assert resample(src, old, new, -1)[0, 0] == 100


def test_finer_and_rotated_target_takes_the_centre_sample() -> None:
    old = GridSpec(0.1, 6, 6, (0.0, 0.0, 0.0))
    src = np.arange(36, dtype=np.int8).reshape(6, 6)
    for new in (
        GridSpec(0.05, 12, 12, (0.0, 0.0, 0.0)),
        GridSpec(0.04, 10, 10, (0.1, 0.12, math.radians(30))),
    ):
        out = resample(src, old, new, -1)
        iy, ix = np.mgrid[0 : new.height, 0 : new.width]
        c = old.world_to_cell(new.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1)))
        ok = old.contains(c)
        expect = np.full(new.width * new.height, -1, dtype=np.int8)
        expect[ok] = src[c[ok, 1], c[ok, 0]]
        np.testing.assert_array_equal(out.ravel(), expect)


def test_unknown_centre_takes_the_observations_inside() -> None:
    old = GridSpec(0.05, 4, 4, (0.0, 0.0, 0.0))
    new = GridSpec(0.2, 1, 1, (0.0, 0.0, 0.0))
    src = np.full((4, 4), -1, dtype=np.int8)
    src[0, 0] = 0
    assert resample(src, old, new, -1)[0, 0] == 0
    logodds = np.zeros((4, 4), dtype=np.float32)  # log-odds: 0 is unobserved
    logodds[3, 0] = -1.5
    assert resample(logodds, old, new, 0.0)[0, 0] == np.float32(-1.5)
