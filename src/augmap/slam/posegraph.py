"""The SLAM pose graph: submap and scan-node poses tied by relative-pose constraints (GTSAM).

Variables are the global poses of submaps (``s<i>``) and of nodes (``x<j>``, one per inserted
scan). Constraints (Hess et al. 2016 sec. V-A, sparse pose adjustment):

* ``intra``: a node matched into a submap during local SLAM (submap^-1 (+) node);
* ``loop``: a node matched by branch-and-bound against a finished submap, under a Huber loss;
* ``local``: consecutive nodes' relative pose from local SLAM;
* ``odom``: consecutive nodes' relative pose from wheel odometry.

The first submap is held by a tight prior. :meth:`PoseGraph.optimize` runs Levenberg-Marquardt
warm-started from the current estimate (GTSAM holds the GIL, so it runs between scan batches).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from augmap.geometry import Pose2

KINDS = ("intra", "loop", "local", "odom")


def _g(p: Pose2) -> gtsam.Pose2:
    return gtsam.Pose2(p.x, p.y, p.yaw)


def _p(g: gtsam.Pose2) -> Pose2:
    return Pose2(g.x(), g.y(), g.theta())


def submap_key(i: int) -> int:
    """The GTSAM key of submap ``i``."""
    return int(gtsam.symbol("s", i))


def node_key(j: int) -> int:
    """The GTSAM key of node (scan) ``j``."""
    return int(gtsam.symbol("x", j))


@dataclass(frozen=True, slots=True)
class Constraint:
    """A relative pose ``relative`` = a^-1 (+) b with standard deviations (m, m, rad).

    ``a``/``b`` are ("s", i) for submaps or ("x", j) for nodes.
    """

    kind: str
    a: tuple[str, int]
    b: tuple[str, int]
    relative: Pose2
    sigmas: tuple[float, float, float]
    huber: float | None = None
    score: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The constraint as a JSON object (pose_graph.json)."""
        return {
            "kind": self.kind,
            "from": f"{self.a[0]}{self.a[1]}",
            "to": f"{self.b[0]}{self.b[1]}",
            "relative": [self.relative.x, self.relative.y, self.relative.yaw],
            "sigmas": list(self.sigmas),
            "huber": self.huber,
            "score": self.score,
        }


class PoseGraph:
    """Submap and node poses with their constraints, optimised by GTSAM."""

    def __init__(self) -> None:
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.constraints: list[Constraint] = []
        self.submaps: dict[int, Pose2] = {}
        self.nodes: dict[int, Pose2] = {}
        self.optimizations = 0
        self.last_error: float | None = None
        self._factor: list[int] = []  # factor index of each constraint in ``graph``
        self.removed: list[int] = []  # indices (into ``constraints``) switched off
        self.largest_correction: tuple[float, float, int] = (0.0, 0.0, -1)
        """(translation m, |yaw| rad, node id) of the largest node move one optimisation made."""

    @staticmethod
    def _key(ref: tuple[str, int]) -> int:
        return submap_key(ref[1]) if ref[0] == "s" else node_key(ref[1])

    def add_submap(self, i: int, pose: Pose2) -> None:
        """Add submap ``i`` at ``pose`` (the first one is anchored by a tight prior); once only."""
        if i in self.submaps:
            return
        self.submaps[i] = pose
        self.values.insert(submap_key(i), _g(pose))
        if len(self.submaps) == 1:
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-6, 1e-6, 1e-7]))
            self.graph.add(gtsam.PriorFactorPose2(submap_key(i), _g(pose), noise))

    def add_node(self, j: int, pose: Pose2) -> None:
        """Add node ``j`` at ``pose`` (initial guess); once only."""
        if j in self.nodes:
            return
        self.nodes[j] = pose
        self.values.insert(node_key(j), _g(pose))

    def add(self, c: Constraint) -> None:
        """Add a constraint (with a Huber loss when it has one)."""
        if c.kind not in KINDS:
            raise ValueError(f"unknown constraint kind {c.kind!r}")
        noise: Any = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(c.sigmas, dtype=np.float64))
        if c.huber is not None:
            huber = gtsam.noiseModel.mEstimator.Huber.Create(c.huber)
            noise = gtsam.noiseModel.Robust.Create(huber, noise)
        self._factor.append(int(self.graph.size()))
        self.graph.add(
            gtsam.BetweenFactorPose2(self._key(c.a), self._key(c.b), _g(c.relative), noise)
        )
        self.constraints.append(c)

    def count(self, kind: str) -> int:
        """Active constraints of a kind (removed ones excluded)."""
        gone = set(self.removed)
        return sum(1 for i, c in enumerate(self.constraints) if c.kind == kind and i not in gone)

    def _pose(self, ref: tuple[str, int]) -> Pose2:
        return self.submaps[ref[1]] if ref[0] == "s" else self.nodes[ref[1]]

    def residuals(self, kind: str = "loop") -> list[tuple[int, float]]:
        """(constraint index, whitened squared residual) of the active constraints of a kind at
        the current estimate: ``|(measured^-1 (+) a^-1 (+) b) / sigmas|^2``."""
        gone = set(self.removed)
        out = []
        for i, c in enumerate(self.constraints):
            if c.kind != kind or i in gone:
                continue
            e = c.relative.between(self._pose(c.a).between(self._pose(c.b)))
            w = np.array([e.x, e.y, e.yaw]) / np.asarray(c.sigmas)
            out.append((i, float(w @ w)))
        return out

    def remove(self, index: int) -> None:
        """Switch a constraint off (its factor leaves the graph; the record stays)."""
        if index in self.removed:
            return
        self.graph.remove(self._factor[index])
        self.removed.append(index)

    def optimize(self, max_iterations: int = 50) -> float:
        """Levenberg-Marquardt from the current estimate; updates :attr:`nodes` / :attr:`submaps`.

        Returns the final graph error.
        """
        if self.graph.size() == 0:
            return 0.0
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(int(max_iterations))
        params.setRelativeErrorTol(1e-6)
        params.setAbsoluteErrorTol(1e-9)
        result = gtsam.LevenbergMarquardtOptimizer(self.graph, self.values, params).optimize()
        self.values = result
        for i in self.submaps:
            self.submaps[i] = _p(result.atPose2(submap_key(i)))
        big = self.largest_correction
        for j in self.nodes:
            new = _p(result.atPose2(node_key(j)))
            d = self.nodes[j].between(new)
            if d.translation_norm() > big[0]:
                big = (d.translation_norm(), abs(d.yaw), j)
            self.nodes[j] = new
        self.largest_correction = big
        self.optimizations += 1
        self.last_error = float(self.graph.error(result))
        return self.last_error

    def to_json(self) -> dict[str, Any]:
        """The graph (poses, edges, loop closures) as a JSON object (pose_graph.json)."""
        return {
            "submaps": [
                {"id": i, "pose": [p.x, p.y, p.yaw]} for i, p in sorted(self.submaps.items())
            ],
            "nodes": [{"id": j, "pose": [p.x, p.y, p.yaw]} for j, p in sorted(self.nodes.items())],
            "edges": [c.to_json() for c in self.constraints if c.kind != "loop"],
            "loop_closures": [
                c.to_json()
                for i, c in enumerate(self.constraints)
                if c.kind == "loop" and i not in set(self.removed)
            ],
            "loop_closures_removed": [self.constraints[i].to_json() for i in sorted(self.removed)],
            "optimizations": self.optimizations,
            "final_error": self.last_error,
        }
