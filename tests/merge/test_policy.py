"""Merge policies: exhaustive truth tables against a plain reference, properties, windows."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.grid.render import UNKNOWN_RGB
from augmap.grid.spec import Window
from augmap.merge.policy import (
    Layers,
    MergeThresholds,
    Policy,
    Source,
    merge_into,
    merge_layers,
    merged_legend,
    merged_rgb,
    provenance_rgb,
    source_legend,
)

SENSOR_VALUES = [-1, 0, 20, 25, 40, 65, 90, 100]
EDIT_CODES = [0, 1, 2, 3]
HUMAN_VALUE = {1: 0, 2: 100, 3: -1}


def cls(v: int) -> str:
    if v < 0 or v > 100:
        return "unknown"
    if v >= 65:
        return "occ"
    if v <= 25:
        return "free"
    return "unknown"


def reference(policy: Policy, r: int, h: int, e: int, o: int, d: int) -> tuple[int, int]:
    """The policies as the module docstring states them, one cell at a time."""
    if policy == Policy.ROBOT_ONLY:
        return r, (Source.ROBOT if 0 <= r <= 100 else Source.NONE)
    if e:
        return HUMAN_VALUE[e], Source.HUMAN
    if policy == Policy.HUMAN_ROBOT:
        c = cls(r)
        return (
            {"occ": 100, "free": 0, "unknown": -1}[c],
            Source.ROBOT if c != "unknown" else Source.NONE,
        )
    named = [(Source.ROBOT, r), (Source.HMD, h), (Source.OBJECTS, o), (Source.DYNAMIC, d)]
    if policy == Policy.MAX:
        best, src = -1, Source.NONE
        for s, v in named:
            if 0 <= v <= 100 and v > best:
                best, src = v, s
        return best, src
    if policy == Policy.HUMAN_HMD_ROBOT:
        if cls(d) == "occ":
            return 100, Source.DYNAMIC
        for s, v in ((Source.OBJECTS, o), (Source.HMD, h), (Source.ROBOT, r)):
            if cls(v) != "unknown":
                return (100 if cls(v) == "occ" else 0), s
        return -1, Source.NONE
    for s, v in named:
        if cls(v) == "occ":
            return 100, s
    for s, v in named[:3]:
        if cls(v) == "free":
            return 0, s
    return -1, Source.NONE


def all_combinations() -> tuple[np.ndarray, ...]:
    combos = list(
        itertools.product(SENSOR_VALUES, SENSOR_VALUES, EDIT_CODES, [-1, 0, 100], [-1, 100])
    )
    a = np.array(combos, dtype=np.int16).T
    shape = (1, a.shape[1])
    return (
        a[0].astype(np.int8).reshape(shape),
        a[1].astype(np.int8).reshape(shape),
        a[2].astype(np.uint8).reshape(shape),
        a[3].astype(np.int8).reshape(shape),
        a[4].astype(np.int8).reshape(shape),
    )


@pytest.mark.parametrize("policy", list(Policy))
def test_truth_table(policy: Policy) -> None:
    r, h, e, o, d = all_combinations()
    aug, prov = merge_layers(Layers(r, h, e, o, d), policy=policy)
    for i in range(r.shape[1]):
        want = reference(
            policy, int(r[0, i]), int(h[0, i]), int(e[0, i]), int(o[0, i]), int(d[0, i])
        )
        assert (int(aug[0, i]), int(prov[0, i])) == (want[0], int(want[1])), (
            policy,
            r[0, i],
            h[0, i],
            e[0, i],
            o[0, i],
            d[0, i],
        )


@pytest.mark.parametrize(
    ("robot", "hmd", "edit", "want", "source"),
    [
        (0, 100, 0, 100, Source.HMD),  # glass: the HMD adds what the LiDAR cannot see
        (100, 0, 0, 100, Source.ROBOT),  # occupied by any sensor wins over free
        (-1, 0, 0, 0, Source.HMD),  # free only from the HMD
        (100, 100, 1, 0, Source.HUMAN),  # a human erases an artefact
        (0, 0, 2, 100, Source.HUMAN),  # a human draws an obstacle
        (100, -1, 3, -1, Source.HUMAN),  # back to no information
        (-1, -1, 0, -1, Source.NONE),
        (50, -1, 0, -1, Source.NONE),  # undecided robot value
    ],
)
def test_default_policy_rows(robot: int, hmd: int, edit: int, want: int, source: Source) -> None:
    a = np.array([[robot]], dtype=np.int8)
    b = np.array([[hmd]], dtype=np.int8)
    c = np.array([[edit]], dtype=np.uint8)
    aug, prov = merge_layers(Layers(a, b, c))
    assert aug[0, 0] == want and prov[0, 0] == source


def test_priority_policy_lets_hmd_free_a_stale_robot_obstacle() -> None:
    layers = Layers(np.array([[100]], np.int8), np.array([[0]], np.int8))
    aug, prov = merge_layers(layers, policy="human>hmd>robot")
    assert aug[0, 0] == 0 and prov[0, 0] == Source.HMD


layer_st = st.integers(0, 2**31 - 1)


@given(layer_st, st.sampled_from([p for p in Policy if p != Policy.ROBOT_ONLY]))
@settings(max_examples=40, deadline=None)
def test_a_human_edit_always_wins(seed: int, policy: Policy) -> None:
    rng = np.random.default_rng(seed)
    shape = (17, 23)
    layers = [rng.integers(-1, 101, shape).astype(np.int8) for _ in range(4)]
    edits = rng.integers(0, 4, shape).astype(np.uint8)
    aug, prov = merge_layers(
        Layers(layers[0], layers[1], edits, layers[2], layers[3]), policy=policy
    )
    human = edits > 0
    assert (prov[human] == Source.HUMAN).all()
    expected = np.select([edits == 1, edits == 2, edits == 3], [0, 100, -1])
    np.testing.assert_array_equal(aug[human], expected[human])
    assert (prov[~human] != Source.HUMAN).all()


@given(
    layer_st,
    st.integers(0, 22),
    st.integers(0, 16),
    st.integers(1, 23),
    st.integers(1, 17),
    st.sampled_from(list(Policy)),
)
@settings(max_examples=40, deadline=None)
def test_window_merge_equals_full(
    seed: int, x0: int, y0: int, w: int, h: int, policy: Policy
) -> None:
    rng = np.random.default_rng(seed)
    shape = (17, 23)
    r, hm, o, d = (rng.integers(-1, 101, shape).astype(np.int8) for _ in range(4))
    e = rng.integers(0, 4, shape).astype(np.uint8)
    layers = Layers(r, hm, e, o, d)
    full, fprov = merge_layers(layers, policy=policy)
    out = np.full(shape, 7, np.int8)
    prov = np.full(shape, 9, np.uint8)
    win = Window(x0, y0, min(23, x0 + w), min(17, y0 + h))
    merge_into(out, prov, win, layers, policy)
    np.testing.assert_array_equal(out[win.slices], full[win.slices])
    np.testing.assert_array_equal(prov[win.slices], fprov[win.slices])
    outside = np.ones(shape, bool)
    outside[win.slices] = False
    assert (out[outside] == 7).all()


def test_missing_layers_are_unknown_and_thresholds_apply() -> None:
    r = np.array([[70, 30]], np.int8)
    aug, prov = merge_layers(Layers(r))
    assert aug.tolist() == [[100, -1]] and prov.tolist() == [[1, 0]]
    aug, _ = merge_layers(Layers(r), thresholds=MergeThresholds(occupied=80, free=30))
    assert aug.tolist() == [[-1, 0]]


def test_bad_inputs() -> None:
    with pytest.raises(InputError, match="unknown merge policy 'best'"):
        merge_layers(Layers(np.zeros((2, 2), np.int8)), policy="best")
    with pytest.raises(InputError, match="layer 'hmd' has shape"):
        merge_layers(Layers(np.zeros((2, 2), np.int8), np.zeros((3, 2), np.int8)))
    with pytest.raises(InputError, match="thresholds"):
        MergeThresholds(occupied=20, free=30)
    with pytest.raises(InputError, match="at least one layer"):
        merge_layers(Layers())


def test_pictures_colour_by_source() -> None:
    aug = np.array([[100, 100, 0, -1]], np.int8)
    prov = np.array([[Source.ROBOT, Source.HMD, Source.ROBOT, Source.NONE]], np.uint8)
    rgb = merged_rgb(aug, prov)
    assert tuple(rgb[0, 0]) == (40, 40, 40) and tuple(rgb[0, 1]) == (0, 140, 255)
    assert tuple(rgb[0, 2]) == (255, 255, 255) and tuple(rgb[0, 3]) == UNKNOWN_RGB
    assert provenance_rgb(prov).shape == (1, 4, 3)
    # every colour the pictures use has its legend entry
    legend = {item.colour for item in merged_legend()}
    assert {tuple(int(v) for v in c) for c in rgb[0]} <= legend
    assert {item.label for item in source_legend()} >= {"robot (SLAM)", "headset", "human edit"}
