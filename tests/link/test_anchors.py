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


def _wall_y(layer: np.ndarray, spec, x0: float, x1: float) -> float:
    """Mean y (m) of the occupied cells of a layer between x0 and x1."""
    occ = layer > 50
    ix0, ix1 = (
        int((x0 - spec.origin[0]) / spec.resolution),
        int((x1 - spec.origin[0]) / spec.resolution),
    )
    iy, _ = np.nonzero(occ[:, ix0:ix1])
    assert len(iy) > 10, "no wall in the headset layer"
    return float(spec.origin[1] + (iy.mean() + 0.5) * spec.resolution)


def test_headset_sweep_rides_loop_closure() -> None:
    """A real virtual-LiDAR sweep of a wall, made where the robot's map had drifted 0.5 m: once
    the loop closes, the sweep's wall moves onto the true wall; the same sweep pinned stays off."""
    import trimesh

    from augmap.grid.spec import GridSpec
    from augmap.hmd.alignment import HmdAlignment
    from augmap.hmd.mesh import make_engine
    from augmap.hmd.sensor import HmdMapper
    from augmap.link.anchors import SweepAnchors

    truth = [Pose2(0.2 * i, 0.0, 0.0) for i in range(60)]
    drift = [Pose2(t.x, t.y + (0.5 if i >= 30 else 0.0), t.yaw) for i, t in enumerate(truth)]
    g = Graph(truth, drift)
    # the headset's mesh (its own frame = the true world here): a floor and the wall at y = 1
    floor = trimesh.creation.box((14.0, 6.0, 0.1))
    floor.apply_translation((7.0, 0.0, -0.05))
    wall = trimesh.creation.box((12.0, 0.1, 2.5))
    wall.apply_translation((6.0, 1.05, 1.25))
    mesh = trimesh.util.concatenate([floor, wall])
    # aligned by a marker seen from the drifted robot: the headset frame lands 0.5 m off
    align = HmdAlignment()
    align.set_manual(0.0, 0.5, 0.0)
    spec = GridSpec(RES, 280, 100, (0.0, -2.0, 0.0))
    mapper = HmdMapper(spec, make_engine(mesh), align)
    head = np.eye(4)
    head[:3, :3] = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # facing +y
    head[:3, 3] = (10.5, 0.0, 1.6)
    assert not mapper.observe(head).empty
    before = _wall_y(mapper.layer_int8(), spec, 9.5, 11.5)
    assert 1.5 - RES <= before <= 1.6 + RES  # the wall (y 1.0-1.1) drawn 0.5 m off, as the map is
    sweeps = SweepAnchors()
    new = sweeps.new_sweeps(mapper)
    assert [k for k, _ in new] == [0] and sweeps.new_sweeps(mapper) == []
    assert sweeps.anchor(new, g) == 1
    assert all(i >= 30 for i in sweeps.anchors.anchors[0].nodes)  # the drifted nodes near it
    assert sweeps.moved(g) == {}
    g.poses = list(truth)  # the loop closes
    fixes = sweeps.moved(g)
    assert set(fixes) == {0}
    assert np.allclose(fixes[0][:2, 3], (0.0, -0.5), atol=1e-6)
    assert not mapper.correct(fixes).empty
    after = _wall_y(mapper.layer_int8(), spec, 9.5, 11.5)
    assert 1.0 - RES <= after <= 1.1 + RES  # on the true wall, within one cell
    assert abs((before - after) - 0.5) <= RES  # pinned in the map frame it would be 0.5 m off
