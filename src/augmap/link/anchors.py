"""Edits and headset observations that ride the pose graph.

A human draws an edit on the map as it looks *now*; a later loop closure may move the wall under
it. An :class:`AnchorSet` ties each edit to the trajectory nodes whose scans observed the place it
was drawn on (the ``k`` nodes with a laser return closest to the edit, within ``radius``) and
stores the edit's points in each node's frame, with weights falling off with that distance. When
the graph is optimised, each point is carried by its nodes (``G_i_new (+) G_i_old^-1 (+) p``,
weighted mean over the anchors) and the edit is re-drawn where the wall now is. The map-frame
geometry the human drew stays in the edit log as it was accepted; the anchored geometry is what
the session paints. An edit made where no node saw anything (open space far from every scan) is
pinned in the map frame, as before.

Headset sweeps ride the graph the same way (:class:`SweepAnchors`): each sweep the headset layer
records is anchored by two points, the wearer's head and a point ahead along the heading, to the
nodes whose scans saw the place the wearer stood. When the graph moves those nodes, the sweep's
rigid planar motion (the one taking the old two-point figure onto the new) becomes a correction
of that sweep's headset-to-map transform, and the headset layer is rebuilt from its recorded
sweeps (:meth:`augmap.hmd.sensor.HmdMapper.correct`): what the wearer mapped near a wall moves
with the wall.

Edits are moved as wholes of their own kind: point lists (cells, strokes, polygons) point by point,
lines by their ends, circles by their centre, axis-aligned rectangles become polygons of their
moved corners.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from augmap.edits.ops import (
    Action,
    CellsEdit,
    CircleEdit,
    Edit,
    LineEdit,
    PolygonEdit,
    RectangleEdit,
    StrokeEdit,
)
from augmap.geometry import Pose2
from augmap.typing import FloatArray


class NodeSource(Protocol):
    """What anchoring needs of a SLAM back end (``augmap.slam.Mapper`` has it)."""

    @property
    def nodes(self) -> Sequence[Any]:  # each with .points: (N, 2) returns in the robot frame
        ...

    def node_poses(self) -> list[Pose2]: ...


def edit_points(edit: Edit) -> FloatArray:
    """The points that define an edit's geometry (map frame), (N, 2)."""
    if isinstance(edit, CellsEdit | StrokeEdit | PolygonEdit):
        return np.asarray(edit.points, dtype=np.float64).reshape(-1, 2)
    if isinstance(edit, LineEdit):
        return np.array([edit.start, edit.end], dtype=np.float64)
    if isinstance(edit, RectangleEdit):
        return np.array(edit.corners(), dtype=np.float64)
    if isinstance(edit, CircleEdit):
        return np.array([edit.center], dtype=np.float64)
    raise TypeError(f"no geometry for edit {type(edit).__name__}")


def with_points(edit: Edit, pts: FloatArray) -> Edit:
    """The same edit (action, widths) with its defining points replaced."""
    tup = tuple((float(x), float(y)) for x, y in pts)
    if isinstance(edit, CellsEdit | StrokeEdit | PolygonEdit):
        return dataclasses.replace(edit, points=tup)
    if isinstance(edit, LineEdit):
        return dataclasses.replace(edit, start=tup[0], end=tup[1])
    if isinstance(edit, RectangleEdit):
        return PolygonEdit(action=edit.action, points=tup)
    if isinstance(edit, CircleEdit):
        return dataclasses.replace(edit, center=tup[0])
    raise TypeError(f"no geometry for edit {type(edit).__name__}")


@dataclass
class Anchor:
    """One edit's anchoring: nodes, weights, and its points in each node's frame."""

    edit_id: int
    edit: Edit  # as accepted (map frame at the time)
    nodes: list[int]
    weights: FloatArray
    local: list[FloatArray]  # per anchor node: the points in that node's frame
    current: FloatArray  # the points where the edit is painted now (map frame)


class AnchorSet:
    """See the module doc.

    Args:
        k: anchor nodes per edit.
        radius: only nodes with a return within this distance of the edit anchor it (m).
        tolerance: an edit is re-drawn when a point moved more than this (m).
    """

    def __init__(self, k: int = 4, radius: float = 2.0, tolerance: float = 0.025) -> None:
        self.k = int(k)
        self.radius = float(radius)
        self.tolerance = float(tolerance)
        self.anchors: dict[int, Anchor] = {}
        self.pinned: set[int] = set()

    def anchor(self, edit_id: int, edit: Edit, source: NodeSource) -> Anchor | None:
        """Tie an accepted edit to the nodes that saw where it lies; None = map-pinned."""
        pts = edit_points(edit)
        poses = source.node_poses()
        if not poses:
            self.pinned.add(edit_id)
            return None
        best: list[tuple[float, int]] = []
        for i, (n, g) in enumerate(zip(source.nodes, poses, strict=False)):
            if not len(n.points):
                continue
            w = g.apply(n.points)
            # distance from the edit to this node's nearest return, point-wise over the edit
            d = np.hypot(
                w[:, 0][None, :] - pts[:, 0][:, None], w[:, 1][None, :] - pts[:, 1][:, None]
            )
            dist = float(d.min(axis=1).mean())
            if dist <= self.radius:
                best.append((dist, i))
        if not best:
            self.pinned.add(edit_id)
            return None
        best.sort()
        chosen = best[: self.k]
        ids = [i for _, i in chosen]
        dists = np.array([d for d, _ in chosen])
        weights = 1.0 / np.maximum(dists, 0.05) ** 2
        weights /= weights.sum()
        local = [poses[i].inverse().apply(pts) for i in ids]
        a = Anchor(edit_id, edit, ids, weights, local, pts.copy())
        self.anchors[edit_id] = a
        return a

    def forget(self, edit_id: int) -> None:
        self.anchors.pop(edit_id, None)
        self.pinned.discard(edit_id)

    def placed(self, a: Anchor, poses: Sequence[Pose2]) -> FloatArray:
        """Where the anchored points are under node poses ``poses``."""
        out = np.zeros_like(a.current)
        for w, i, loc in zip(a.weights, a.nodes, a.local, strict=True):
            out += w * poses[i].apply(loc)
        return out

    def moved(self, source: NodeSource) -> dict[int, Edit]:
        """Edits whose anchored geometry moved beyond the tolerance: id -> edit to paint."""
        poses = source.node_poses()
        out: dict[int, Edit] = {}
        for a in self.anchors.values():
            if max(a.nodes) >= len(poses):
                continue
            new = self.placed(a, poses)
            if float(np.max(np.hypot(*(new - a.current).T))) > self.tolerance:
                a.current = new
                out[a.edit_id] = with_points(a.edit, new)
        return out


def max_shift(a: FloatArray, b: FloatArray) -> float:
    return float(np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])))


def point_segment_distance(
    p: FloatArray, a: tuple[float, float], b: tuple[float, float]
) -> FloatArray:
    """Distance of points ``p`` (N, 2) to the segment a-b."""
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    t = np.clip(((p[:, 0] - ax) * dx + (p[:, 1] - ay) * dy) / max(L2, 1e-12), 0.0, 1.0)
    return np.asarray(np.hypot(p[:, 0] - (ax + t * dx), p[:, 1] - (ay + t * dy)))


__all__ = [
    "Anchor",
    "AnchorSet",
    "edit_points",
    "max_shift",
    "point_segment_distance",
    "with_points",
]


def planar_motion(
    a0: tuple[float, float],
    b0: tuple[float, float],
    a1: tuple[float, float],
    b1: tuple[float, float],
) -> FloatArray:
    """The 4x4 rigid motion in the plane (rotation about z, translation) that takes the figure
    a0-b0 to a1-b1: a0 onto a1, the direction a0->b0 onto a1->b1."""
    th = math.atan2(b1[1] - a1[1], b1[0] - a1[0]) - math.atan2(b0[1] - a0[1], b0[0] - a0[0])
    c, s = math.cos(th), math.sin(th)
    m = np.eye(4)
    m[:2, :2] = ((c, -s), (s, c))
    m[0, 3] = a1[0] - (c * a0[0] - s * a0[1])
    m[1, 3] = a1[1] - (s * a0[0] + c * a0[1])
    return m


class SweepAnchors:
    """Headset sweeps riding the pose graph (see the module doc).

    Args:
        k, radius, tolerance: as :class:`AnchorSet` (radius around the wearer's position).
        lever: the distance (m) of the second anchored point ahead of the head.
    """

    def __init__(
        self, k: int = 4, radius: float = 3.0, tolerance: float = 0.025, lever: float = 1.5
    ) -> None:
        self.anchors = AnchorSet(k, radius, tolerance)
        self.lever = float(lever)
        self.seen = 0  # sweeps of the mapper looked at so far

    def new_sweeps(self, mapper: Any) -> list[tuple[int, FloatArray]]:
        """The sweeps ``mapper`` (an :class:`~augmap.hmd.sensor.HmdMapper`) recorded since the
        last call: index and the 4x4 head pose in the map frame where the sweep is placed.
        Call it where the mapper is changed (the session thread)."""
        if mapper is None:
            return []
        eps = mapper.alignment.epochs
        out = []
        for k in range(self.seen, len(mapper.observations)):
            o = mapper.observations[k]
            m = eps[o.epoch].matrix() @ o.matrix()
            fix = mapper.corrections.get(k)
            out.append((k, m if fix is None else fix @ m))
        self.seen = len(mapper.observations)
        return out

    def anchor(self, sweeps: Sequence[tuple[int, FloatArray]], source: NodeSource) -> int:
        """Anchor sweeps (index, map-frame head pose); returns how many found nodes."""
        n = 0
        for k, m in sweeps:
            h = (float(m[0, 3]), float(m[1, 3]))
            fx, fy = float(m[0, 0]), float(m[1, 0])
            yaw = math.atan2(fy, fx) if math.hypot(fx, fy) > 1e-6 else 0.0
            q = (h[0] + self.lever * math.cos(yaw), h[1] + self.lever * math.sin(yaw))
            fig = LineEdit(action=Action.OCCUPY, start=h, end=q)
            n += self.anchors.anchor(int(k), fig, source) is not None
        return n

    def moved(self, source: NodeSource) -> dict[int, FloatArray]:
        """Sweeps whose anchors moved beyond the tolerance: index -> map-frame correction."""
        out: dict[int, FloatArray] = {}
        for k, e in self.anchors.moved(source).items():
            a = self.anchors.anchors[k].edit
            assert isinstance(a, LineEdit) and isinstance(e, LineEdit)
            out[k] = planar_motion(a.start, a.end, e.start, e.end)
        return out
