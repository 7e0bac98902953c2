"""Giving way: out of a mover's lane, through known free space only."""

from __future__ import annotations

import math

import numpy as np

from augmap.grid.spec import GridSpec
from augmap.nav.yielding import Mover, YieldConfig, in_the_way, lane, yield_spot

RES = 0.05


def _corridor_with_doorway() -> tuple[GridSpec, np.ndarray]:
    """A room (y < 3) and a corridor (y > 3.2) joined by a 1 m doorway at x in [4.5, 5.5];
    costs: 0 free, 254 lethal walls, 253 inscribed around them."""
    spec = GridSpec(RES, 200, 120)  # 10 m x 6 m
    cost = np.zeros(spec.shape, dtype=np.uint8)
    iy, ix = np.mgrid[0 : spec.height, 0 : spec.width]
    x, y = (ix + 0.5) * RES, (iy + 0.5) * RES
    wall = (np.abs(y - 3.1) < 0.1) & ~((x > 4.5) & (x < 5.5))
    cost[wall] = 254
    from scipy import ndimage

    d = ndimage.distance_transform_edt(~wall) * RES
    cost[(d > 0) & (d <= 0.2)] = 253
    return spec, cost


def test_a_robot_in_a_doorway_is_in_the_way_of_a_person_coming_through() -> None:
    cfg = YieldConfig()
    person = Mover((5.0, 5.0), (0.0, -1.2), 0.25, -math.pi / 2)  # in the corridor, coming down
    assert in_the_way((5.0, 3.1), 0.2, [person], cfg) == [0]
    assert in_the_way((2.0, 1.5), 0.2, [person], cfg) == []  # far away, out of the lane
    # a person who stopped in front of the robot still has a lane (facing the robot)
    stopped = Mover((5.0, 3.9), (0.0, 0.0), 0.25, -math.pi / 2)
    a, b, hw = lane(stopped, 0.2, cfg)
    assert np.hypot(*(b - a)) >= cfg.min_reach and hw > 0.45
    assert in_the_way((5.0, 3.1), 0.2, [stopped], cfg) == [0]


def test_the_place_to_wait_is_out_of_the_lane_on_the_robots_side() -> None:
    spec, cost = _corridor_with_doorway()
    person = Mover((5.0, 5.0), (0.0, -1.2), 0.25, -math.pi / 2)
    spot = yield_spot(cost, spec, (5.0, 2.9), 0.2, [person], YieldConfig())
    assert spot is not None
    (x, y), travel = spot
    _, _, hw = lane(person, 0.2, YieldConfig())
    assert y < 3.0  # stayed in the room (never through the person)
    assert abs(x - 5.0) >= hw  # out of the lane
    assert travel < 2.0  # near
    c = spec.world_to_cell([[x, y]])[0]
    assert cost[c[1], c[0]] < 253


def test_never_into_unknown_space() -> None:
    spec, cost = _corridor_with_doorway()
    # all unknown (255) but a strip along the doorway's axis: the only known cells lie in the
    # person's lane, so there is nowhere to go
    iy, ix = np.mgrid[0 : spec.height, 0 : spec.width]
    x, y = (ix + 0.5) * RES, (iy + 0.5) * RES
    cost[np.abs(x - 5.0) > 0.3] = 255
    person = Mover((5.0, 5.0), (0.0, -1.2), 0.25, -math.pi / 2)
    assert yield_spot(cost, spec, (5.0, 2.9), 0.2, [person], YieldConfig()) is None
    # the room known on one side only: the spot is there, never in the unknown side
    spec, cost = _corridor_with_doorway()
    cost[(y < 3.0) & (x < 4.7)] = 255
    spot = yield_spot(cost, spec, (5.0, 2.9), 0.2, [person], YieldConfig())
    assert spot is not None
    c = spec.world_to_cell([spot[0]])[0]
    assert cost[c[1], c[0]] < 253 and spot[0][0] > 5.0


def test_a_vehicles_wide_lane_needs_a_farther_place() -> None:
    spec, cost = _corridor_with_doorway()
    person = Mover((1.0, 4.2), (1.2, 0.0), 0.25, 0.0)
    forklift = Mover((1.0, 4.2), (1.5, 0.0), 0.9, 0.0)
    near = yield_spot(cost, spec, (5.0, 4.2), 0.2, [person], YieldConfig())
    far = yield_spot(cost, spec, (5.0, 4.2), 0.2, [forklift], YieldConfig())
    assert near is not None and far is not None
    assert far[1] > near[1]


def test_a_person_can_step_around_a_robot_in_the_open_not_in_a_doorway() -> None:
    from augmap.nav.yielding import passing_room

    spec, cost = _corridor_with_doorway()
    person = Mover((5.0, 5.0), (0.0, -1.2), 0.25, -math.pi / 2)
    cfg = YieldConfig()
    # in the doorway: 0.5 m each side to the jambs, too little room to pass
    left, right = passing_room(cost, spec, (5.0, 3.1), -math.pi / 2)
    assert left < 0.6 and right < 0.6
    assert in_the_way((5.0, 3.1), 0.2, [person], cfg, cost, spec) == [0]
    # in the open room below, the same person walks around the robot
    person2 = Mover((5.0, 2.5), (0.0, -1.2), 0.25, -math.pi / 2)
    assert in_the_way((5.0, 1.5), 0.2, [person2], cfg, cost, spec) == []
    # a vehicle never swerves
    fork = Mover((5.0, 2.5), (0.0, -1.2), 0.9, -math.pi / 2)
    assert in_the_way((5.0, 1.5), 0.2, [fork], cfg, cost, spec) == [0]
