"""A small session with a robot map, edits (one keep-out) and objects, for the viewer tests."""

from __future__ import annotations

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams
from augmap.session import ObjectFootprint, Session


@pytest.fixture
def session() -> Session:
    spec = GridSpec(0.05, 120, 80, (-1.0, -0.5, 0.0))
    s = Session(spec, costmap=CostmapParams(robot_radius=0.1, inflation_radius=0.3))
    robot = np.zeros(spec.shape, dtype=np.int8)
    robot[0, :] = robot[-1, :] = 100
    robot[:, 0] = robot[:, -1] = 100
    robot[50:, 90:] = -1
    s.set_robot_map(robot)
    s.apply_edits(
        [
            {"op": "rectangle", "action": "keepout", "points": [[1.0, 1.0], [2.0, 2.0]]},
            {
                "op": "line",
                "action": "occupy",
                "points": [[0.0, 0.5], [3.0, 0.5]],
                "thickness": 0.05,
            },
        ],
        author="ann",
    )
    s.set_objects(
        [
            ObjectFootprint("t1", "table", ((3.0, 2.0), (4.0, 2.0), (4.0, 2.8), (3.0, 2.8))),
            ObjectFootprint("c1", "chair", ((0.2, 2.5), (0.6, 2.5), (0.6, 2.9), (0.2, 2.9))),
        ]
    )
    s.set_robot_pose(Pose2(0.5, 1.5, 0.3))
    return s
