"""Fuzzy avoidance controller: agreement with scikit-fuzzy, rule behaviour, bad configs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.nav.fuzzy import (
    DEFAULT_RULES,
    FuzzyConfig,
    FuzzyController,
    bearing_to_angle,
    nearest_obstacle,
    trapmf,
    zone_of,
)


def skfuzzy_system(cfg: FuzzyConfig):  # type: ignore[no-untyped-def]
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    D = ctrl.Antecedent(np.linspace(0, cfg.max_range, 301), "distance")
    A = ctrl.Antecedent(np.linspace(0, 180, 361), "angle")
    L = ctrl.Consequent(cfg.output_universe(), "left")
    R = ctrl.Consequent(cfg.output_universe(), "right")
    for k, p in cfg.distance_sets.items():
        D[k] = fuzz.trapmf(D.universe, list(p))
    for k, p in cfg.angle_sets.items():
        A[k] = fuzz.trapmf(A.universe, list(p))
    for k, p in cfg.output_sets.items():
        L[k] = fuzz.trapmf(L.universe, list(p))
        R[k] = fuzz.trapmf(R.universe, list(p))
    rules = [ctrl.Rule(D[d] & A[a], (L[lo], R[ro])) for (d, a), (lo, ro) in cfg.rules.items()]
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules))


@pytest.fixture(scope="module")
def controller() -> FuzzyController:
    return FuzzyController()


def test_matches_scikit_fuzzy(controller: FuzzyController) -> None:
    sim = skfuzzy_system(controller.config)
    rng = np.random.default_rng(1)
    d = np.concatenate([rng.uniform(0, 3, 60), [0.0, 0.35, 0.8, 1.2, 1.8, 3.0]])
    a = np.concatenate([rng.uniform(0, 180, 60), [0.0, 45.0, 60.0, 90.0, 135.0, 180.0]])
    exact = controller.evaluate(d, a)
    for i in range(d.size):
        sim.input["distance"] = d[i]
        sim.input["angle"] = a[i]
        sim.compute()
        assert sim.output["left"] == pytest.approx(exact[i, 0], abs=1e-3)
        assert sim.output["right"] == pytest.approx(exact[i, 1], abs=1e-3)


def test_lookup_surface_matches_exact_inference(controller: FuzzyController) -> None:
    rng = np.random.default_rng(2)
    d = rng.uniform(0, 3.5, 2000)
    a = rng.uniform(0, 180, 2000)
    exact = controller.evaluate(d, a) * controller.config.max_delta
    fast = np.array([controller.decide(float(x), float(y)) for x, y in zip(d, a, strict=True)])
    assert np.abs(fast - exact).max() < 5e-3 * controller.config.max_delta


@pytest.mark.parametrize(
    ("distance", "angle", "turn"),
    [
        (0.2, 160.0, "right"),
        (0.2, 20.0, "left"),
        (0.2, 90.0, "left"),
        (1.0, 150.0, "right"),
        (1.0, 30.0, "left"),
    ],
)
def test_turns_away_from_obstacles(
    controller: FuzzyController, distance: float, angle: float, turn: str
) -> None:
    dl, dr = controller.decide(distance, angle)
    assert (dl > dr) if turn == "right" else (dr > dl)


def test_far_or_nothing_seen_keeps_speed(controller: FuzzyController) -> None:
    for a in (0.0, 90.0, 180.0):
        assert controller.decide(2.9, a) == pytest.approx((0.0, 0.0), abs=1e-12)
        assert controller.decide(math.inf, a) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_near_ahead_turns_harder_than_medium(controller: FuzzyController) -> None:
    nl, nr = controller.decide(0.2, 90.0)
    ml, mr = controller.decide(1.0, 90.0)
    assert nl < 0.0
    assert ml < 0.0
    assert nr - nl > mr - ml > 0.0


def test_step_applies_and_clamps(controller: FuzzyController) -> None:
    vl, vr = controller.step(0.3, 0.3, 0.2, 160.0)
    dl, dr = controller.decide(0.2, 160.0)
    assert (vl, vr) == pytest.approx((0.3 + dl, 0.3 + dr))
    vl, vr = controller.step(0.5, 0.5, 0.2, 160.0, v_max=0.5)
    assert vl == 0.5
    assert vr < 0.5


def test_weighted_average_variant_agrees_in_sign() -> None:
    wa = FuzzyController(FuzzyConfig(defuzzification="weighted_average"))
    cg = FuzzyController()
    rng = np.random.default_rng(4)
    d = rng.uniform(0, 3, 500)
    a = rng.uniform(0, 180, 500)
    e1, e2 = wa.evaluate(d, a), cg.evaluate(d, a)
    strong = np.abs(e2) > 0.05
    assert (np.sign(e1[strong]) == np.sign(e2[strong])).all()
    # one rule fully on: the output is that set's centre of gravity
    dl, _ = wa.evaluate([0.1], [170.0])[0]
    assert dl == pytest.approx(wa.config.set_centre("increase"), abs=1e-6)


def test_zones_and_bearings() -> None:
    assert zone_of(0.0) == "right"
    assert zone_of(59.99) == "right"
    assert zone_of(60.0) == "center"
    assert zone_of(120.0) == "left"
    assert zone_of(180.0) == "left"
    with pytest.raises(InputError, match="181"):
        zone_of(181.0)
    np.testing.assert_allclose(bearing_to_angle([-math.pi / 2, 0.0, math.pi / 2]), [0, 90, 180])


def test_nearest_obstacle_in_front_half() -> None:
    bearings = np.linspace(-math.pi, math.pi, 361)
    ranges = np.full(361, 4.0)
    ranges[0] = 0.1  # behind the robot: ignored
    ranges[200] = 0.7
    ranges[201] = np.nan
    d, a = nearest_obstacle(ranges, bearings)
    assert d == pytest.approx(0.7)
    assert a == pytest.approx(math.degrees(bearings[200]) + 90)
    assert nearest_obstacle([np.inf], [0.0]) == (math.inf, 90.0)
    with pytest.raises(InputError, match="differ in length"):
        nearest_obstacle([1.0, 2.0], [0.0])


def test_trapmf_shapes() -> None:
    x = np.array([0.0, 0.5, 1.0, 2.0, 2.5, 3.0])
    np.testing.assert_allclose(trapmf(x, 0, 1, 2, 3), [0, 0.5, 1, 1, 0.5, 0])
    np.testing.assert_allclose(trapmf(x, 0, 0, 1, 2), [1, 1, 1, 0, 0, 0])


def test_bad_configs_are_named() -> None:
    with pytest.raises(InputError, match="distance_sets"):
        FuzzyConfig(distance_sets={"near": (0, 0, 1, 2)})
    with pytest.raises(InputError, match=r"angle_sets\['left'\]"):
        FuzzyConfig(
            angle_sets={
                "right": (0, 0, 45, 75),
                "center": (45, 75, 105, 135),
                "left": (180, 135, 180, 180),
            }
        )
    bad = dict(DEFAULT_RULES)
    bad[("near", "left")] = ("faster", "decrease")
    with pytest.raises(InputError, match="faster"):
        FuzzyConfig(rules=bad)
    with pytest.raises(InputError, match="max_range"):
        FuzzyConfig(max_range=0.0)


def test_rule_table_is_readable(controller: FuzzyController) -> None:
    rows = controller.rule_table()
    assert len(rows) == 9
    assert {"distance": "near", "angle": "left", "left": "increase", "right": "decrease"} in rows
