"""Edits anchored to trajectory nodes follow a loop closure; map-pinned ones do not."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from augmap.edits.ops import Action, LineEdit, PolygonEdit, RectangleEdit
from augmap.geometry import Pose2
from augmap.link.anchors import AnchorSet, edit_points, point_segment_distance, with_points

RES = 0.05
WALL = ((0.0, 1.0), (12.0, 1.0))  # a corridor wall at y = 1 (map frame, truth)


@dataclass
class _Node:
    points: np.ndarray  # returns in the robot frame


class Graph:
    """Nodes along a corridor; each node's scan sees the wall at y = 1 from where it truly is."""

    def __init__(self, truth: list[Pose2], estimate: list[Pose2]) -> None:
        xs = np.linspace(-3.0, 3.0, 61)
        self.nodes = []
        for t in truth:
            wall = np.stack([t.x + xs, np.full_like(xs, 1.0)], axis=1)
            back = np.stack([t.x + xs, np.full_like(xs, -1.5)], axis=1)
            self.nodes.append(_Node(t.inverse().apply(np.concatenate([wall, back]))))
        self.poses = list(estimate)

    def node_poses(self) -> list[Pose2]:
        return list(self.poses)


def _wall_in_map(g: Graph, ids: range) -> float:
    """Where the map (nodes' returns at their current poses) puts the wall: mean y."""
    ys = []
    for i in ids:
        w = g.poses[i].apply(g.nodes[i].points)
        ys.append(w[w[:, 1] > 0, 1])
    return float(np.concatenate(ys).mean())


def test_edit_rides_loop_closure() -> None:
    # first pass along the corridor (nodes 0-29), accurate; the way back (30-59) has drifted
    # 0.5 m sideways by the time it returns: its scans draw the wall 0.5 m off until the loop
    # closes and the optimiser moves those nodes back.
    truth = [Pose2(0.2 * i, 0.0, 0.0) for i in range(60)]
    drift = [Pose2(t.x, t.y + (0.5 if i >= 30 else 0.0), t.yaw) for i, t in enumerate(truth)]
    g = Graph(truth, drift)
    late = range(30, 60)
    assert abs(_wall_in_map(g, late) - 1.5) < 1e-9  # the map shows the wall where it looks
    # a human draws a line on the wall as the map shows it near the late nodes
    drawn = LineEdit(action=Action.OCCUPY, start=(7.0, 1.5), end=(10.0, 1.5), thickness=0.1)
    anchors = AnchorSet()
    a = anchors.anchor(7, drawn, g)
    assert a is not None and all(i >= 30 for i in a.nodes)  # the nodes that saw that spot
    assert anchors.moved(g) == {}  # nothing moved yet
    # the loop closes: optimised poses put the late nodes back on the truth
    g.poses = list(truth)
    moved = anchors.moved(g)
    assert set(moved) == {7}
    new = edit_points(moved[7])
    wall_now = _wall_in_map(g, late)
    assert abs(wall_now - 1.0) < 1e-9
    on_wall = point_segment_distance(new, *WALL)
    pinned = point_segment_distance(edit_points(drawn), *WALL)
    assert on_wall.max() <= RES  # within one cell of the wall
    assert pinned.min() >= 0.5 - 1e-9  # the same edit pinned in the map frame: 0.5 m off
    assert isinstance(moved[7], LineEdit) and moved[7].thickness == 0.1
    assert a.edit is drawn  # the accepted map-frame geometry is kept


def test_far_from_every_scan_is_pinned() -> None:
    truth = [Pose2(0.2 * i, 0.0, 0.0) for i in range(10)]
    g = Graph(truth, truth)
    anchors = AnchorSet(radius=1.0)
    far = PolygonEdit(action=Action.KEEPOUT, points=((50, 50), (51, 50), (51, 51)))
    assert anchors.anchor(1, far, g) is None and 1 in anchors.pinned


def test_rectangle_moves_as_polygon() -> None:
    r = RectangleEdit(action=Action.FREE, corner0=(0.0, 0.0), corner1=(1.0, 2.0))
    p = with_points(r, edit_points(r) + 0.5)
    assert isinstance(p, PolygonEdit) and p.points[0] == (0.5, 0.5)
