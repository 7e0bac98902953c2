"""The timed obstacle layer: 3D points between the floor and the robot's top, and holes."""

from __future__ import annotations

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.grid.spec import GridSpec
from augmap.nav.obstacles import TimedObstacleLayer, TimedObstacleParams


def _layer(**kw: float) -> TimedObstacleLayer:
    return TimedObstacleLayer(GridSpec(0.1, 40, 40), TimedObstacleParams(**kw))  # type: ignore[arg-type]


def _cell(layer: TimedObstacleLayer, x: float, y: float, now: float) -> bool:
    c = layer.spec.world_to_cell([[x, y]])[0]
    return bool(layer.mask(now)[c[1], c[0]])


def test_a_low_box_below_the_scan_plane_is_marked_and_expires() -> None:
    layer = _layer(lifetime=5.0)
    # the top of an empty pallet at 0.14 m, seen by a depth camera: a few points per cell
    pts = np.array([[1.52, 1.52, 0.14], [1.55, 1.57, 0.13], [1.58, 1.51, 0.14]])
    assert layer.add_points(0.0, pts, sensor_xy=(0.5, 0.5)) == 1
    assert _cell(layer, 1.55, 1.55, 4.9) and not _cell(layer, 1.55, 1.55, 5.1)
    # the floor itself marks nothing; one noisy pixel marks nothing
    assert layer.add_points(0.0, [[2.5, 2.5, 0.01], [2.55, 2.55, -0.02], [3.05, 3.05, 0.3]]) == 0


def test_what_is_above_the_robot_is_ignored_and_a_hole_is_marked() -> None:
    layer = _layer(z_max=1.3)
    assert layer.add_points(0.0, [[1.05, 1.05, 1.6], [1.06, 1.04, 1.7]]) == 0
    # points below the floor: the floor is missing (a pit)
    assert layer.add_points(0.0, [[2.05, 2.05, -0.6], [2.04, 2.06, -0.7]]) == 1
    assert layer.negative.sum() == 1


def test_seeing_the_floor_clears_a_mark_and_far_points_do_not_count() -> None:
    layer = _layer(lifetime=100.0, max_range=3.0)
    layer.add_points(0.0, [[1.05, 1.05, 0.3], [1.04, 1.06, 0.3]])
    assert _cell(layer, 1.05, 1.05, 1.0)
    layer.add_points(1.0, [[1.05, 1.05, 0.0]])  # the box was taken away
    assert not _cell(layer, 1.05, 1.05, 1.1)
    far = [[3.85, 3.85, 0.4], [3.86, 3.84, 0.4]]
    assert layer.add_points(2.0, far, sensor_xy=(0.0, 0.0)) == 0


def test_bad_params() -> None:
    with pytest.raises(InputError):
        TimedObstacleParams(z_min=0.5, z_max=0.4)
    with pytest.raises(InputError):
        TimedObstacleParams(floor_band=0.1)
