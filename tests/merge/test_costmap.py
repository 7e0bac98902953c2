"""nav2 cost values, inflation (two backends), keep-out, publisher scaling, mask export."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.grid.mapio import read_map
from augmap.grid.spec import GridSpec, Window
from augmap.merge.costmap import (
    CostmapParams,
    build_costmap,
    costmap_to_occupancy_grid,
    costmap_window,
    static_costs,
    write_keepout_mask,
)

RES = 0.05
NO_INFLATION = CostmapParams(robot_radius=0.0, inflation_radius=0.0)


def nav2_cost(d_m: float, inscribed: float, k: float) -> int:
    """nav2 InflationLayer::computeCost for a distance in metres (independent reference)."""
    if d_m == 0:
        return 254
    if d_m <= inscribed:
        return 253
    return int(252 * math.exp(-k * (d_m - inscribed)))


def single_obstacle(n: int = 41) -> tuple[np.ndarray, GridSpec]:
    occ = np.zeros((n, n), dtype=np.int8)
    occ[n // 2, n // 2] = 100
    return occ, GridSpec(RES, n, n, (-1.0, -1.0, 0.0))


@pytest.mark.parametrize("backend", ["scipy", "numba"])
def test_inflation_matches_nav2_formula_around_one_obstacle(backend: str) -> None:
    occ, spec = single_obstacle()
    p = CostmapParams(robot_radius=0.22, inflation_radius=0.6, cost_scaling_factor=2.5)
    cost = build_costmap(occ, spec, p, backend=backend)
    c = occ.shape[0] // 2
    rc = math.ceil(0.6 / RES)
    iy, ix = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    dcells = np.hypot(ix - c, iy - c)
    for y in range(occ.shape[0]):
        for x in range(occ.shape[1]):
            expect = nav2_cost(dcells[y, x] * RES, 0.22, 2.5) if dcells[y, x] <= rc else 0
            assert cost[y, x] == expect, (x, y, dcells[y, x])
    assert cost[c, c] == 254
    assert cost[c, c + 4] == 253  # 0.20 m <= inscribed radius
    assert 0 < cost[c, c + 5] < 253  # 0.25 m: graded
    assert cost[c, c + rc + 1] == 0


def test_unknown_options_and_static_interpretation() -> None:
    occ = np.array([[-1, 0, 50, 99, 100]], dtype=np.int8)
    assert static_costs(occ, "unknown").tolist() == [[255, 0, 0, 0, 254]]
    assert static_costs(occ, "free").tolist() == [[0, 0, 0, 0, 254]]
    assert static_costs(occ, "lethal").tolist() == [[254, 0, 0, 0, 254]]
    assert static_costs(occ, "unknown", lethal_threshold=65).tolist() == [[255, 0, 0, 254, 254]]
    scaled = static_costs(occ, "unknown", trinary=False).tolist()[0]
    assert scaled == [255, 0, 127, 251, 254]


def test_unknown_cells_keep_no_information_unless_inscribed() -> None:
    occ = np.full((21, 21), -1, dtype=np.int8)
    occ[10, 10] = 100
    spec = GridSpec(RES, 21, 21)
    for backend in ("scipy", "numba"):
        cost = build_costmap(occ, spec, CostmapParams(0.1, 0.4), backend=backend)
        assert cost[10, 12] == 253  # 0.10 m: inscribed overwrites unknown
        assert cost[10, 14] == 255  # graded cost does not (inflate_unknown false)
        p = CostmapParams(0.1, 0.4, inflate_unknown=True)
        cost2 = build_costmap(occ, spec, p, backend=backend)
        assert 0 < cost2[10, 14] < 253


def test_inscribed_ring_exists_even_without_inflation_radius() -> None:
    occ, spec = single_obstacle(21)
    cost = build_costmap(occ, spec, CostmapParams(robot_radius=0.1, inflation_radius=0.0))
    assert cost[10, 12] == 253
    assert cost[10, 13] == 0


def test_keepout_is_lethal_and_not_inflated_by_default() -> None:
    occ = np.zeros((30, 30), dtype=np.int8)
    occ[0:3, 0:3] = -1
    keep = np.zeros((30, 30), dtype=bool)
    keep[10:15, 10:15] = True
    keep[0:2, 0:2] = True
    spec = GridSpec(RES, 30, 30)
    cost = build_costmap(occ, spec, CostmapParams(0.1, 0.5), keepout=keep)
    assert (cost[keep] == 254).all()  # also over unknown cells
    assert (cost[~keep & (occ == 0)] == 0).all()
    p = CostmapParams(0.1, 0.5, inflate_keepout=True)
    inflated = build_costmap(occ, spec, p, keepout=keep)
    assert inflated[12, 16] == 253
    assert 0 < inflated[12, 19] < 253
    graded = np.zeros((30, 30), dtype=np.int8)
    graded[5, 5] = 50
    graded[6, 6] = 100
    c = build_costmap(occ, spec, NO_INFLATION, keepout=graded)
    assert c[5, 5] == 127 and c[6, 6] == 254


def test_publisher_scaling_is_nav2s_table() -> None:
    cost = np.arange(256, dtype=np.uint8)
    og = costmap_to_occupancy_grid(cost)
    assert og.dtype == np.int8
    assert og[0] == 0 and og[1] == 1 and og[252] == 98
    assert og[253] == 99 and og[254] == 100 and og[255] == -1
    assert (np.diff(og[1:253].astype(int)) >= 0).all()
    assert og[127] == 1 + (97 * 126) // 251


grids = st.integers(min_value=8, max_value=48).flatmap(
    lambda n: st.tuples(
        st.just(n),
        st.integers(min_value=8, max_value=48),
        st.integers(min_value=0, max_value=2**31 - 1),
        st.floats(min_value=0.0, max_value=0.4),
        st.floats(min_value=0.0, max_value=0.8),
    )
)


@given(grids)
@settings(max_examples=60, deadline=None)
def test_backends_agree(args: tuple[int, int, int, float, float]) -> None:
    h, w, seed, robot, infl = args
    rng = np.random.default_rng(seed)
    occ = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(h, w), p=[0.1, 0.8, 0.1])
    spec = GridSpec(RES, w, h)
    p = CostmapParams(robot, infl)
    a = build_costmap(occ, spec, p, backend="scipy")
    b = build_costmap(occ, spec, p, backend="numba")
    np.testing.assert_array_equal(a, b)


@given(
    st.integers(min_value=0, max_value=2**31 - 1),
    st.integers(0, 59),
    st.integers(0, 59),
    st.integers(1, 12),
    st.integers(1, 12),
)
@settings(max_examples=40, deadline=None)
def test_window_update_equals_full_rebuild(seed: int, x0: int, y0: int, ww: int, wh: int) -> None:
    rng = np.random.default_rng(seed)
    occ = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(60, 60), p=[0.1, 0.85, 0.05])
    keep = np.zeros((60, 60), dtype=bool)
    keep[40:50, 5:15] = True
    spec = GridSpec(RES, 60, 60)
    p = CostmapParams(robot_radius=0.15, inflation_radius=0.35)
    cost = build_costmap(occ, spec, p, keep)
    win = Window(x0, y0, min(60, x0 + ww), min(60, y0 + wh))
    values = np.array([-1, 0, 100], dtype=np.int8)
    occ[win.slices] = rng.choice(values, size=(win.height, win.width))
    written = costmap_window(occ, spec, win, cost, p, keep)
    np.testing.assert_array_equal(cost, build_costmap(occ, spec, p, keep))
    assert written.ix0 <= win.ix0 and written.ix1 >= win.ix1


def test_keepout_mask_export_round_trip(tmp_path: Path) -> None:
    spec = GridSpec(0.1, 20, 10, (-2.0, 3.0, 0.0))
    keep = np.zeros(spec.shape, dtype=bool)
    keep[2:5, 3:9] = True
    mask_yaml, info = write_keepout_mask(tmp_path / "keepout.yaml", keep, spec)
    assert mask_yaml.name == "keepout.yaml" and (tmp_path / "keepout.pgm").is_file()
    m = read_map(mask_yaml)
    assert m.spec == spec
    np.testing.assert_array_equal(m.data, np.where(keep, 100, 0).astype(np.int8))
    assert info == tmp_path / "keepout_filter_info.yaml"
    params = yaml.safe_load(info.read_text())
    p = params["costmap_filter_info_server"]["ros__parameters"]
    assert p["type"] == 0 and p["base"] == 0.0 and p["multiplier"] == 1.0
    mask_server = params["filter_mask_server"]["ros__parameters"]
    assert mask_server["yaml_filename"] == "keepout.yaml"
    assert mask_server["topic_name"] == p["mask_topic"]


def test_bad_inputs_are_named() -> None:
    occ, spec = single_obstacle(11)
    with pytest.raises(InputError, match="unknown must be one of"):
        CostmapParams(unknown="maybe")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="robot_radius"):
        CostmapParams(robot_radius=-1.0)
    with pytest.raises(InputError, match="inflation_radius"):
        CostmapParams(inflation_radius=float("nan"))
    with pytest.raises(InputError, match="cost_scaling_factor must be a number"):
        CostmapParams(cost_scaling_factor="3")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="lethal_threshold"):
        CostmapParams(lethal_threshold=0)
    with pytest.raises(InputError, match="inflate_unknown must be true or false"):
        CostmapParams(inflate_unknown=1)  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"unknown costmap parameter.*radius"):
        CostmapParams().replace(radius=0.3)
    with pytest.raises(InputError, match="does not match the spec"):
        build_costmap(occ[:5], spec)
    with pytest.raises(InputError, match="keepout mask shape"):
        build_costmap(occ, spec, keepout=np.zeros((3, 3), dtype=bool))
    with pytest.raises(InputError, match="backend"):
        build_costmap(occ, spec, CostmapParams(0.1, 0.2), backend="gpu")


@given(
    st.integers(0, 2**31 - 1),
    st.sampled_from(["default", "human>hmd>robot", "human>robot", "max", "robot_only"]),
    st.booleans(),
    st.sampled_from(["numba", "scipy"]),
)
@settings(max_examples=30, deadline=None)
def test_fused_merge_costmap_equals_separate_passes(
    seed: int, policy: str, inflate_keep: bool, backend: str
) -> None:
    from augmap.merge.costmap import merge_costmap
    from augmap.merge.policy import Layers, merge_layers

    rng = np.random.default_rng(seed)
    shape = (37, 53)
    spec = GridSpec(RES, 53, 37)
    r, h, o, d = (rng.choice(np.array([-1, 0, 30, 70, 100], np.int8), shape) for _ in range(4))
    e = rng.integers(0, 4, shape).astype(np.uint8)
    keep = rng.random(shape) < 0.05
    obs = rng.random(shape) < 0.02
    layers = Layers(r, h, e, o, d)
    aug, prov = merge_layers(layers, policy=policy)
    p = CostmapParams(0.1, 0.3, inflate_keepout=inflate_keep)
    want = build_costmap(aug, spec, p, keep, obstacles=obs, backend=backend)
    out = np.empty(shape, np.int8)
    pv = np.empty(shape, np.uint8)
    got = merge_costmap(
        spec, out, pv, layers, policy, None, p, keep, obstacles=obs, backend=backend
    )
    np.testing.assert_array_equal(out, aug)
    np.testing.assert_array_equal(pv, prov)
    np.testing.assert_array_equal(got, want)


def test_params_defaults_json_and_replace() -> None:
    p = CostmapParams()
    assert (p.robot_radius, p.inflation_radius, p.cost_scaling_factor) == (0.22, 0.55, 3.0)
    assert p.inflation_cells(0.05) == 11  # ceil(0.55 / 0.05)
    assert CostmapParams.from_json(p.to_json()) == p
    q = p.replace(robot_radius=1, unknown="lethal")
    assert q.robot_radius == 1.0 and isinstance(q.robot_radius, float) and q.unknown == "lethal"
    assert p.robot_radius == 0.22  # frozen: replace made a copy
    with pytest.raises(AttributeError):
        p.robot_radius = 0.3  # type: ignore[misc]
    # the default is what every entry point uses: inflation is on
    occ, spec = single_obstacle(21)
    assert build_costmap(occ, spec)[10, 14] == 253  # 0.20 m <= 0.22 m
