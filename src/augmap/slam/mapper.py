"""The SLAM pipeline: scans in, robot poses and the robot map out (Hess et al. 2016 structure).

(Over 800 lines on purpose: the pipeline's per-scan order, local matching, insertion, loop
search, the statistical gates and the graph, reads top to bottom as one loop over the scans.)

Per scan (local SLAM, in the *local* frame):

1. the returns (within ``max_range``) are moved into the robot frame through the laser offset and
   voxel-filtered; no-return beams never become hits;
2. the pose is predicted from the scan-to-scan odometry delta (or, without odometry, by repeating
   the last matched motion);
3. a real-time correlative search around the prediction, then a bicubic least-squares refinement,
   matches the scan against the older of the two active submaps;
4. the motion filter decides whether the scan becomes a graph node; nodes are inserted into both
   active submaps (a new submap starts every ``submap_scans`` insertions and the older one is
   finished at twice that, building its branch-and-bound pyramid).

Back end: each node gets intra-submap constraints, a local-SLAM constraint to the previous node
(and an odometry one), and is searched by branch-and-bound against nearby finished submaps; a
finished submap is searched against older nearby nodes. Matches above ``loop_min_score`` become
Huber-robust loop closures; the graph is optimised with GTSAM every ``optimize_every_n_nodes``.

Every input scan gets a pose: its local pose composed with the optimisation correction of the
bracketing nodes (interpolated by scan index, never by time, since real logs' timestamps run
backwards).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.geometry import Pose2, wrap_angle
from augmap.grid.occupancy import LogOddsParams, OccupancyLayer
from augmap.grid.spec import GridSpec
from augmap.slam.config import SlamConfig
from augmap.slam.logs import ScanRecord
from augmap.slam.matching import (
    MatchResult,
    angular_step,
    branch_and_bound,
    correlative_match,
    paired_z,
    refine_pose,
)
from augmap.slam.odometry import TrustTest
from augmap.slam.posegraph import Constraint, PoseGraph
from augmap.slam.submaps import ProbabilityParams, Submap
from augmap.typing import FloatArray

CHI2_3_MEDIAN = 2.365974  # median of the chi-square distribution with 3 degrees of freedom

__all__ = ["Mapper", "Node", "SlamConfig", "voxel_filter"]


def voxel_filter(points: FloatArray, size: float) -> FloatArray:
    """Keep the first point (in beam order) of each ``size`` voxel; order preserved."""
    if size <= 0 or len(points) < 2:
        return points
    keys = np.floor(points / size).astype(np.int64) + (1 << 31)
    k = (keys[:, 0] << 32) | keys[:, 1]
    _, first = np.unique(k, return_index=True)
    return points[np.sort(first)]


def _ranges(idx: list[int], limit: int = 12) -> str:
    """'3-7, 12, 40-41' (at most ``limit`` runs, then '...')."""
    runs: list[tuple[int, int]] = []
    for i in sorted(idx):
        if runs and i <= runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], i)
        else:
            runs.append((i, i))
    txt = [f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:limit]]
    return ", ".join(txt) + (", ..." if len(runs) > limit else "")


def adaptive_voxel_filter(points: FloatArray, max_length: float, min_points: int) -> FloatArray:
    """The coarsest voxel filter (edge <= ``max_length``) that keeps >= ``min_points`` points
    (Cartographer's ``AdaptiveVoxelFilter``): a scan's point count then follows the scene, not
    the laser's beam count. Scans with at most ``min_points`` points pass unchanged."""
    if max_length <= 0 or len(points) <= min_points:
        return points
    out = voxel_filter(points, max_length)
    if len(out) >= min_points:
        return out
    high = max_length
    while high > 1e-2 * max_length:
        low = high / 2.0
        out = voxel_filter(points, low)
        if len(out) >= min_points:
            while high / low > 1.1:
                mid = 0.5 * (low + high)
                cand = voxel_filter(points, mid)
                if len(cand) >= min_points:
                    low, out = mid, cand
                else:
                    high = mid
            return out
        high = low
    return out


@dataclass
class Node:
    """A scan inserted into the map (a pose-graph node)."""

    id: int
    scan_index: int
    timestamp: float
    local: Pose2
    points: FloatArray  # returns in the robot frame
    frees: FloatArray  # no-return ray ends in the robot frame
    sensor: tuple[float, float]  # laser position in the robot frame
    loop_points: FloatArray
    loop_step: float
    travel: float = 0.0  # path length of the local trajectory up to this node (m)
    submaps: list[int] = field(default_factory=list)


@dataclass
class _Tracked:
    timestamp: float
    timestamp_text: str
    local: Pose2
    node: int  # last node at or before this scan, -1 if none
    inserted: bool
    laser_offset: Pose2


class _Sampler:
    """Cartographer's fixed-ratio sampler: pulses so that pulses / samples stays at ``ratio``."""

    __slots__ = ("n", "pulses", "ratio")

    def __init__(self, ratio: float) -> None:
        self.ratio = ratio
        self.n = 0
        self.pulses = 0

    def pulse(self) -> bool:
        self.n += 1
        if self.pulses < self.ratio * self.n:
            self.pulses += 1
            return True
        return False


_PENDING = 32  # loop-closure candidates kept per submap for the pairwise test


@dataclass
class _Candidate:
    """A verified loop match waiting for (or given) the support of another."""

    node: int
    travel: float
    implied: Pose2  # the submap's pose in the local frame that the match implies
    relative: Pose2  # the match: the node in the submap's frame
    score: float
    jump: Pose2  # how far the match moves the node from its current estimate


class Mapper:
    """Online 2D LiDAR SLAM: feed scans in file order with :meth:`add_scan`, then :meth:`finish`.

    Poses are the robot's (the frame the odometry refers to) in the map frame; the map frame is
    the odometry frame at the first scan (identity when there is no odometry).
    """

    def __init__(self, config: SlamConfig | None = None) -> None:
        self.config = config or SlamConfig()
        c = self.config
        self._pparams = ProbabilityParams(
            c.local.p_hit, c.local.p_miss, c.local.p_min, c.local.p_max
        )
        self.graph = PoseGraph()
        self.submaps: list[Submap] = []
        self.active: list[Submap] = []
        self.nodes: list[Node] = []
        self.scans: list[_Tracked] = []
        self._samplers: dict[int, _Sampler] = {}
        self._last_local: Pose2 | None = None
        self._last_delta = Pose2()
        self._last_odom: Pose2 | None = None
        self._last_node_local: Pose2 | None = None
        self._last_node_time = 0.0
        self._travel = 0.0  # path length of the local trajectory at the newest node (m)
        self._closure_travel: dict[int, float] = {}  # submap -> path length at its last closure
        self._nodes_since_opt = 0
        self._finished = False
        self._prev_node_odom: Pose2 | None = None
        self._want_opt = False
        self._odom_fault = False  # an odometry step since the last node was rejected
        self._trust = TrustTest(
            c.motion.odom_trust_rms,
            c.motion.odom_trust_bias,
            c.motion.odom_trust_window,
            c.motion.odom_trust_min_scans,
        )
        self._match_score = math.nan
        self.match_scores: list[float] = []  # local match score per scan (NaN: not matched)
        self.rejected_odometry: list[int] = []  # scans whose odometry step was rejected
        # removed loop closure -> how far it disagreed with the map (m, at the scan's points)
        self.removed_shift: dict[int, float] = {}
        self._pending: dict[int, list[_Candidate]] = {}  # submap -> unconfirmed matches
        self._settled: dict[int, list[_Candidate]] = {}  # submap -> recent accepted matches
        self._xy: FloatArray | None = None  # node positions cache (see _node_positions)
        self._xy_opt = -1
        # finished submaps' trajectories, sampled: node ids, start offset per submap, submap ids
        self._traj_nodes = np.zeros(0, dtype=np.int64)
        self._traj_start = np.zeros(0, dtype=np.int64)
        self._traj_submaps: list[int] = []
        self.timing: dict[str, float] = {"local": 0.0, "insert": 0.0, "loop": 0.0, "optimize": 0.0}
        self.counts: dict[str, int] = {
            "loop_searches": 0,
            "loop_closures": 0,
            "loop_removed": 0,
            "loop_ambiguous": 0,
            "loop_inconsistent": 0,
            "loop_unconfirmed": 0,
            "csm": 0,
            "no_points": 0,
            "heading_from_odometry": 0,
            "odom_rejected": 0,
            "csm_wide": 0,
        }

    # ------------------------------------------------------------------------------------------
    # helpers
    def _points(self, scan: ScanRecord) -> tuple[FloatArray, FloatArray]:
        """(returns, no-return ray ends) in the robot frame."""
        c = self.config
        r = scan.ranges.astype(np.float64)
        a = scan.angles()
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(r)
            lo = max(c.range.min_range, scan.range_min)
            nor_thr = scan.range_max - c.range.no_return_margin
            hit = finite & (r > lo) & (r < nor_thr) & (r <= c.range.max_range)
            nor = np.isposinf(r) | (finite & ((r >= nor_thr) | (r > c.range.max_range)))
        cs, sn = np.cos(a), np.sin(a)
        hp = np.stack([r[hit] * cs[hit], r[hit] * sn[hit]], axis=1)
        off = scan.laser_offset
        hp = off.apply(hp) if len(hp) else np.zeros((0, 2))
        hp = voxel_filter(hp, c.range.voxel_filter_size)
        if c.range.missing_data_ray_length > 0 and nor.any():
            L = c.range.missing_data_ray_length
            fp = off.apply(np.stack([L * cs[nor], L * sn[nor]], axis=1))
        else:
            fp = np.zeros((0, 2))
        return hp, fp

    def _correction(self) -> Pose2:
        """map <- local transform of the current estimate (from the newest optimised submap)."""
        for sm in reversed(self.submaps):
            g = self.graph.submaps.get(sm.index)
            if g is not None:
                return g @ sm.local_pose.inverse()
        return Pose2()

    def _recent_closure(self, submap: int) -> float:
        """Path length at the last loop closure to this submap or its neighbours (+-2)."""
        return max(
            (self._closure_travel.get(k, -math.inf) for k in range(submap - 2, submap + 3)),
            default=-math.inf,
        )

    def _pair_travel(self, n: Node, sm: Submap) -> float:
        """Path travelled since a node and a submap were last tied together (the submap was
        built, or a loop closed near either): how far local SLAM may have drifted between them."""
        s_travel = self.nodes[sm.node_ids[-1]].travel
        if n.travel >= s_travel:  # node after the submap
            base = max(s_travel, self._recent_closure(sm.index))
            d = n.travel - base
        else:  # an older node against a newly finished submap
            base = max([n.travel] + [self._recent_closure(k) for k in n.submaps])
            d = s_travel - base
        return max(d, 0.0)

    def _pair_window(self, n: Node, sm: Submap) -> tuple[float, float]:
        """Search window for a node/submap pair: grows with the travel since they were tied."""
        return self._loop_window(self._pair_travel(n, sm))

    def _loop_window(self, travel: float) -> tuple[float, float]:
        c = self.config
        lin = min(c.loop.linear_window, c.loop.min_linear_window + c.loop.window_growth * travel)
        span = max(c.loop.linear_window - c.loop.min_linear_window, 1e-9)
        frac = (lin - c.loop.min_linear_window) / span
        ang = c.loop.min_angular_window + frac * (c.loop.angular_window - c.loop.min_angular_window)
        return lin, math.radians(ang)

    # ------------------------------------------------------------------------------------------
    def add_scan(self, scan: ScanRecord) -> Pose2:
        """Track one scan (file order); returns the robot pose in the map frame."""
        if self._finished:
            raise RuntimeError("Mapper.finish() was called; create a new Mapper")
        c = self.config
        t0 = time.perf_counter()
        pts, frees = self._points(scan)
        odom = scan.odom
        self._match_score = math.nan
        # -- prediction
        if self._last_local is None:
            local = odom if odom is not None else Pose2()
            pred = local
        else:
            if odom is not None and self._last_odom is not None:
                delta = self._last_odom.between(odom)
            else:
                delta = self._last_delta
            pred = self._last_local @ delta
            local = pred
            matching = self.active[0] if self.active else None
            # standing still, odometry and scans agree trivially: only moving scans count
            moving = delta.translation_norm() > 0.01 or abs(delta.yaw) > 0.0035
            if matching is not None and len(pts) >= 10:
                local, free_yaw, fault = self._match_local(
                    matching,
                    pts,
                    pred,
                    odom is not None,
                    self._last_local @ self._last_delta,
                )
                if fault:
                    self.counts["odom_rejected"] += 1
                    self.rejected_odometry.append(len(self.scans))
                    self._odom_fault = True
                elif odom is not None and free_yaw is not None and moving:
                    self._trust.update(wrap_angle(free_yaw - pred.yaw))
            elif len(pts) < 10:
                self.counts["no_points"] += 1
        if self._last_local is not None:
            self._last_delta = self._last_local.between(local)
        self._last_local = local
        self._last_odom = odom
        self.timing["local"] += time.perf_counter() - t0
        # -- motion filter
        insert = len(pts) >= 10 and (
            self._last_node_local is None
            or self._last_node_local.between(local).translation_norm() > c.motion.max_distance
            or abs(wrap_angle(local.yaw - self._last_node_local.yaw))
            > math.radians(c.motion.max_angle)
            or abs(scan.timestamp - self._last_node_time) > c.motion.max_time
        )
        if insert:
            self._insert_node(scan, local, pts, frees)
        node = self.nodes[-1].id if self.nodes else -1
        self.match_scores.append(self._match_score)
        self.scans.append(
            _Tracked(scan.timestamp, scan.timestamp_text, local, node, insert, scan.laser_offset)
        )
        return self._correction() @ local

    @property
    def odom_trusted(self) -> bool:
        """Whether the heading currently follows the odometry prediction."""
        mode = self.config.motion.rotation_prior
        return mode == "prediction" or (mode == "auto" and self._trust.trusted)

    def _odometry_fault(
        self, sm: Submap, pts: FloatArray, nominal: MatchResult, wide: MatchResult
    ) -> bool:
        """Whether the scan rejects the odometry prediction in favour of the wide search:
        the points fit the wide search's pose better than the best pose the odometry window
        allows by more than ``odom_fault_z`` standard errors (:func:`paired_z`). Aliasing
        along a corridor moves the pose with almost no gain; a wrong odometry step (a slipping
        wheel, a reversing robot whose odometry lost the sign) gains on most points."""
        z = paired_z(
            sm.grid,
            sm.origin,
            sm.resolution,
            pts,
            (wide.x, wide.y, wide.yaw),
            (nominal.x, nominal.y, nominal.yaw),
            self.config.local.p_min,
        )
        return z > self.config.motion.odom_fault_z

    def _match_local(
        self, sm: Submap, pts: FloatArray, pred: Pose2, has_odom: bool, cv_pred: Pose2
    ) -> tuple[Pose2, float | None, bool]:
        """(matched local pose, the search's own heading (not pulled by the prediction) or
        None, whether the scan rejected this odometry step)."""
        c = self.config
        inv = sm.local_pose.inverse()
        p_s = inv @ pred
        init = (p_s.x, p_s.y, p_s.yaw)
        target = (p_s.x, p_s.y)
        use_csm = c.local.csm_enabled or not has_odom
        free_yaw: float | None = None
        fault = False
        mode = c.motion.rotation_prior if has_odom else "search"
        if mode == "auto":
            mode = "prediction" if self._trust.trusted else "search"
        csm_wr = (
            c.local.csm_rotation_cost_trusted if mode == "prediction" else c.local.csm_rotation_cost
        )
        if use_csm:
            step = max(angular_step(pts, sm.resolution), math.radians(c.local.csm_min_angle_step))
            if has_odom:
                m = correlative_match(
                    sm.grid,
                    sm.origin,
                    sm.resolution,
                    pts,
                    init,
                    c.local.csm_linear_window,
                    math.radians(c.local.csm_angular_window),
                    step,
                    c.local.csm_translation_cost,
                    csm_wr,
                    c.local.p_min,
                    yaw_margin=c.local.csm_yaw_margin,
                    free_rotation_cost=c.local.csm_rotation_cost,
                )
            if not has_odom or m.at_edge:
                # no odometry, or the scan's best fit lies beyond the odometry window: search
                # the laser-only window around the constant-velocity prediction
                q = inv @ cv_pred
                w = correlative_match(
                    sm.grid,
                    sm.origin,
                    sm.resolution,
                    pts,
                    (q.x, q.y, q.yaw),
                    c.local.csm_linear_window_no_odom,
                    math.radians(c.local.csm_angular_window_no_odom),
                    step,
                    c.local.csm_translation_cost_no_odom,
                    c.local.csm_rotation_cost_no_odom,
                    c.local.p_min,
                )
                self.counts["csm_wide"] += 1
                # the test needs a start: a few scans' submap and constant-velocity guess are
                # no evidence against odometry (the same warm-up as the trust test's)
                warm = self._trust.n >= c.motion.odom_trust_min_scans
                if not has_odom or (warm and self._odometry_fault(sm, pts, m, w)):
                    fault = has_odom
                    m = w
                    target = (w.x, w.y)
                    mode = "search"
            self.counts["csm"] += 1
            init = (m.x, m.y, m.yaw)
            if not has_odom:
                target = (m.x, m.y)
            if m.free_yaw is not None and not fault:
                free_yaw = (sm.local_pose @ Pose2(0.0, 0.0, m.free_yaw)).yaw
        if mode == "prediction":
            w_r, target_yaw = c.local.rotation_weight_trusted, p_s.yaw
        else:
            w_r, target_yaw = c.local.rotation_weight, init[2]
        self.counts["heading_from_odometry"] += int(mode == "prediction" and not fault)
        r = refine_pose(
            sm.grid,
            sm.origin,
            sm.resolution,
            pts,
            init,
            target=target,
            occupied_weight=c.local.occupied_weight,
            translation_weight=c.local.translation_weight,
            rotation_weight=w_r,
            max_iterations=c.local.iterations,
            p_min=c.local.p_min,
            target_yaw=target_yaw,
        )
        self._match_score = r.score
        return sm.local_pose @ Pose2(r.x, r.y, r.yaw), free_yaw, fault

    def _insert_node(
        self, scan: ScanRecord, local: Pose2, pts: FloatArray, frees: FloatArray
    ) -> None:
        c = self.config
        t0 = time.perf_counter()
        if self._last_node_local is not None:
            self._travel += self._last_node_local.between(local).translation_norm()
        prev = self.nodes[-1] if self.nodes else None
        # submap life cycle (Cartographer's ActiveSubmaps2D)
        if not self.active or self.active[-1].num_scans >= c.local.submap_scans:
            corr = self._correction()
            sm = Submap(len(self.submaps), local, c.local.resolution, self._pparams)
            self.submaps.append(sm)
            self.active.append(sm)
            self.graph.add_submap(sm.index, corr @ sm.local_pose)
            self._samplers[sm.index] = _Sampler(c.loop.sampling_ratio)
        off = scan.laser_offset
        rng = np.hypot(pts[:, 0] - off.x, pts[:, 1] - off.y)
        lp = pts[rng <= c.loop.max_point_range]
        if len(lp) < 10:
            lp = pts
        node = Node(
            len(self.nodes),
            len(self.scans),
            scan.timestamp,
            local,
            pts,
            frees,
            (off.x, off.y),
            lp,
            angular_step(lp, c.local.resolution),
            self._travel,
        )
        self.nodes.append(node)
        corr = self._correction()
        self.graph.add_node(node.id, corr @ local)
        sid = node.id + 1
        for sm in self.active:
            rel = sm.local_pose.between(local)
            sm.insert(rel, pts, frees, node.sensor, sid)
            sm.node_ids.append(node.id)
            node.submaps.append(sm.index)
            self.graph.add(
                Constraint(
                    "intra",
                    ("s", sm.index),
                    ("x", node.id),
                    rel,
                    (
                        c.graph.intra_sigma_xy,
                        c.graph.intra_sigma_xy,
                        math.radians(c.graph.intra_sigma_yaw),
                    ),
                )
            )
        if prev is not None:
            self.graph.add(
                Constraint(
                    "local",
                    ("x", prev.id),
                    ("x", node.id),
                    prev.local.between(local),
                    (
                        c.graph.local_sigma_xy,
                        c.graph.local_sigma_xy,
                        math.radians(c.graph.local_sigma_yaw),
                    ),
                )
            )
            if (
                c.graph.odom_sigma_xy > 0
                and scan.odom is not None
                and self._prev_node_odom is not None
                and not self._odom_fault
            ):
                self.graph.add(
                    Constraint(
                        "odom",
                        ("x", prev.id),
                        ("x", node.id),
                        self._prev_node_odom.between(scan.odom),
                        (
                            c.graph.odom_sigma_xy,
                            c.graph.odom_sigma_xy,
                            math.radians(c.graph.odom_sigma_yaw),
                        ),
                    )
                )
        self._prev_node_odom = scan.odom
        self._odom_fault = False
        self._last_node_local = local
        self._last_node_time = scan.timestamp
        finished: Submap | None = None
        if len(self.active) == 2 and self.active[0].num_scans >= 2 * c.local.submap_scans:
            finished = self.active.pop(0)
            finished.finish(c.loop.depth)
            samples = self._trajectory_samples(finished)
            self._traj_start = np.append(self._traj_start, len(self._traj_nodes))
            self._traj_nodes = np.append(self._traj_nodes, samples)
            self._traj_submaps.append(finished.index)
        self.timing["insert"] += time.perf_counter() - t0
        if c.loop.enabled:
            t1 = time.perf_counter()
            self._search_node(node)
            if finished is not None:
                self._search_submap(finished)
            self.timing["loop"] += time.perf_counter() - t1
        self._nodes_since_opt += 1
        due = (
            c.graph.optimize_every_n_nodes > 0
            and self._nodes_since_opt >= c.graph.optimize_every_n_nodes
        )
        early = self._want_opt and self._nodes_since_opt >= 30
        if due or early:
            self.optimize(c.graph.optimize_iterations)
            self._want_opt = False

    # ------------------------------------------------------------------------------------------
    # loop closure
    def _node_global(self, n: Node) -> Pose2:
        g = self.graph.nodes.get(n.id)
        return g if g is not None else self._correction() @ n.local

    def _try_match(self, sm: Submap, n: Node) -> bool:
        c = self.config
        lin, ang = self._pair_window(n, sm)
        assert sm.precomputed is not None
        gs = self.graph.submaps[sm.index]
        gn = self._node_global(n)
        rel = gs.between(gn)
        self.counts["loop_searches"] += 1
        m = branch_and_bound(
            sm.precomputed,
            n.loop_points,
            (rel.x, rel.y, rel.yaw),
            lin,
            ang,
            c.loop.min_score,
            n.loop_step,
        )
        if m is None:
            return False
        rival = branch_and_bound(
            sm.precomputed,
            n.loop_points,
            (rel.x, rel.y, rel.yaw),
            lin,
            ang,
            m.score * (1.0 - c.loop.ambiguity_margin),
            n.loop_step,
            exclude=(m.x, m.y, c.loop.ambiguity_radius),
        )
        if rival is not None:
            z = paired_z(
                sm.grid,
                sm.origin,
                sm.resolution,
                n.loop_points,
                (m.x, m.y, m.yaw),
                (rival.x, rival.y, rival.yaw),
                c.local.p_min,
            )
            if z < c.loop.unique_z:
                self.counts["loop_ambiguous"] += 1
                return False
        r = refine_pose(
            sm.grid,
            sm.origin,
            sm.resolution,
            n.points,
            (m.x, m.y, m.yaw),
            target=(m.x, m.y),
            occupied_weight=c.loop.occupied_weight,
            translation_weight=c.loop.translation_weight,
            rotation_weight=c.loop.rotation_weight,
            max_iterations=c.loop.iterations,
            p_min=c.local.p_min,
        )
        jump = rel.between(Pose2(r.x, r.y, r.yaw))
        sigma = c.loop.prior_sigma + c.loop.drift_rate * self._pair_travel(n, sm)
        if jump.translation_norm() > c.loop.consistency_z * sigma:
            # the match moves the node farther than local SLAM can have drifted since the two
            # were tied: another place that looks alike, or a map smeared at long range
            self.counts["loop_inconsistent"] += 1
            return False
        meas = Pose2(r.x, r.y, r.yaw)
        if not c.loop.pairwise:
            self._add_closure(sm, n, meas, m.score, jump)
            return True
        # pairwise consistency: the submap pose this match implies in the local frame (where
        # local SLAM's nodes never move) must agree with another match of the same submap from
        # a node nearby along the path, within the local drift between the two nodes
        implied = n.local @ meas.inverse()
        horizon = c.loop.prior_sigma / max(c.loop.drift_rate, 1e-9)
        cand = _Candidate(n.id, n.travel, implied, meas, m.score, jump)
        pending = self._pending.setdefault(sm.index, [])
        settled = self._settled.setdefault(sm.index, [])

        def agree(o: _Candidate) -> bool:
            dt = abs(o.travel - cand.travel)
            if dt > horizon or o.node == cand.node:
                return False
            sig = c.loop.prior_sigma + c.loop.drift_rate * dt
            d = o.implied.between(cand.implied)
            return d.translation_norm() <= c.loop.consistency_z * sig

        support = [o for o in pending if agree(o)]
        if not support and not any(agree(o) for o in settled):
            pending.append(cand)
            del pending[:-_PENDING]
            self.counts["loop_unconfirmed"] += 1
            return False
        for o in [*support, cand]:
            if o in pending:
                pending.remove(o)
                self.counts["loop_unconfirmed"] -= 1
            settled.append(o)
            self._add_closure(sm, self.nodes[o.node], o.relative, o.score, o.jump)
        del settled[:-_PENDING]
        return True

    def _add_closure(self, sm: Submap, n: Node, z: Pose2, score: float, jump: Pose2) -> None:
        c = self.config
        self.graph.add(
            Constraint(
                "loop",
                ("s", sm.index),
                ("x", n.id),
                z,
                (
                    c.graph.loop_sigma_xy,
                    c.graph.loop_sigma_xy,
                    math.radians(c.graph.loop_sigma_yaw),
                ),
                c.graph.loop_huber,
                score,
            )
        )
        self.counts["loop_closures"] += 1
        if jump.translation_norm() > 0.5 or abs(jump.yaw) > math.radians(5.0):
            self._want_opt = True  # a large correction: optimise soon so the windows hold
        self._closure_travel[sm.index] = self._travel
        for k in n.submaps:
            self._closure_travel[k] = self._travel

    def _node_positions(self) -> FloatArray:
        """Global (x, y) of every node, current estimate (cached until the graph changes)."""
        k = len(self.nodes)
        start = 0
        if self._xy is not None and self._xy_opt == self.graph.optimizations:
            start = len(self._xy)
            if start == k:
                return self._xy
        corr = self._correction()
        xy = np.empty((k, 2))
        if start:
            assert self._xy is not None
            xy[:start] = self._xy
        for n in self.nodes[start:]:
            g = self.graph.nodes.get(n.id)
            p = g if g is not None else corr @ n.local
            xy[n.id] = (p.x, p.y)
        self._xy, self._xy_opt = xy, self.graph.optimizations
        return self._xy

    def _trajectory_samples(self, sm: Submap) -> list[int]:
        """Node ids along the submap's own trajectory, about every metre (for distance tests)."""
        ids, last = [], -math.inf
        for j in sm.node_ids:
            t = self.nodes[j].travel
            if t - last >= 1.0 or j == sm.node_ids[-1]:
                ids.append(j)
                last = t
        return ids

    def _search_node(self, n: Node) -> None:
        c = self.config
        gn = self._node_global(n)
        finished = [sm for sm in self.submaps if sm.finished and sm.index not in n.submaps]
        if not finished:
            return
        if c.loop.distance_to == "trajectory":
            xy = self._node_positions()
            d = np.hypot(xy[self._traj_nodes, 0] - gn.x, xy[self._traj_nodes, 1] - gn.y)
            dmin = np.minimum.reduceat(d, self._traj_start)
            near = dict(zip(self._traj_submaps, dmin.tolist(), strict=True))
        for sm in finished:
            if c.loop.distance_to == "trajectory":
                dist = near[sm.index]
            else:
                gs = self.graph.submaps[sm.index]
                dist = math.hypot(gs.x - gn.x, gs.y - gn.y)
            if dist > c.loop.max_distance:
                continue
            if not self._samplers[sm.index].pulse():
                continue
            self._try_match(sm, n)

    def _search_submap(self, sm: Submap) -> None:
        c = self.config
        members = set(sm.node_ids)
        sampler = self._samplers[sm.index]
        older = [n for n in self.nodes if n.id not in members and n.id <= sm.node_ids[-1]]
        if not older:
            return
        xy = self._node_positions()
        ids = np.array([n.id for n in older])
        if c.loop.distance_to == "trajectory":
            k = self._traj_submaps.index(sm.index)
            end = self._traj_start[k + 1] if k + 1 < len(self._traj_start) else None
            tx = xy[self._traj_nodes[self._traj_start[k] : end]]
            dist = np.full(len(ids), np.inf)
            for p in tx:  # one vectorised pass per trajectory sample (about one per metre)
                np.minimum(dist, np.hypot(xy[ids, 0] - p[0], xy[ids, 1] - p[1]), out=dist)
        else:
            gs = self.graph.submaps[sm.index]
            dist = np.hypot(xy[ids, 0] - gs.x, xy[ids, 1] - gs.y)
        for n, dn in zip(older, dist.tolist(), strict=True):
            if dn > c.loop.max_distance:
                continue
            if not sampler.pulse():
                continue
            self._try_match(sm, n)

    # ------------------------------------------------------------------------------------------
    def optimize(self, iterations: int) -> None:
        """Optimise the pose graph (``iterations`` at most) now."""
        t0 = time.perf_counter()
        self.graph.optimize(iterations)
        self._nodes_since_opt = 0
        self.timing["optimize"] += time.perf_counter() - t0

    def finish(self) -> None:
        """Final optimisation (``final_iterations``); afterwards poses are final."""
        if self._finished:
            return
        if self.nodes:
            t0 = time.perf_counter()
            self.optimize(self.config.graph.final_iterations)
            for _ in range(3):
                if not self.verify_loop_closures():
                    break
                self.optimize(self.config.graph.final_iterations)
            self.timing["final_optimize"] = time.perf_counter() - t0
        self._finished = True

    def verify_loop_closures(self) -> int:
        """Remove the loop closures whose residual at the current estimate is an outlier.

        A closure's squared whitened residual is chi-square with 3 degrees of freedom when its
        noise model is right; the model's scale is estimated robustly from all closures (their
        median over the chi-square median, at least 1), and a closure beyond
        ``loop.outlier_chi2`` times that scale is removed. Returns how many were removed.
        """
        res = self.graph.residuals("loop")
        if not res:
            return 0
        chi = np.array([r for _, r in res])
        scale = max(1.0, float(np.median(chi)) / CHI2_3_MEDIAN)
        bad = [i for i, r in res if r > self.config.loop.outlier_chi2 * scale]
        for i in bad:
            self.removed_shift[i] = self._closure_shift(i)
            self.graph.remove(i)
        self.counts["loop_removed"] += len(bad)
        return len(bad)

    def _closure_shift(self, index: int) -> float:
        """How far (m) a loop closure disagrees with the current estimate, measured where it
        matters: the largest displacement it implies for the matched scan's points."""
        c = self.graph.constraints[index]
        g = self.graph
        a = g.submaps[c.a[1]] if c.a[0] == "s" else g.nodes[c.a[1]]
        e = c.relative.between(a.between(g.nodes[c.b[1]]))
        pts = self.nodes[c.b[1]].loop_points
        if len(pts) == 0:
            return e.translation_norm()
        return float(np.max(np.hypot(*(e.apply(pts) - pts).T)))

    # ------------------------------------------------------------------------------------------
    # results
    @property
    def loop_closures(self) -> int:
        """Loop closures in the graph (found and not removed by verification)."""
        return self.counts["loop_closures"] - self.counts["loop_removed"]

    def node_poses(self) -> list[Pose2]:
        """Global (map-frame) pose of every node, current estimate."""
        return [self._node_global(n) for n in self.nodes]

    @property
    def poses(self) -> list[Pose2]:
        """Robot pose in the map frame of every scan added so far, in input order."""
        if not self.scans:
            return []
        if not self.nodes:
            return [s.local for s in self.scans]
        g = self.node_poses()
        corr = [gp @ n.local.inverse() for gp, n in zip(g, self.nodes, strict=True)]
        node_scan = np.array([n.scan_index for n in self.nodes])
        out: list[Pose2] = []
        for i, s in enumerate(self.scans):
            a = s.node
            if a < 0:
                out.append(corr[0] @ s.local)
                continue
            b = a + 1
            if b >= len(self.nodes) or node_scan[a] == i:
                out.append(corr[a] @ s.local)
                continue
            fa = (i - node_scan[a]) / float(node_scan[b] - node_scan[a])
            ca, cb = corr[a], corr[b]
            dyaw = wrap_angle(cb.yaw - ca.yaw)
            ci = Pose2(ca.x + fa * (cb.x - ca.x), ca.y + fa * (cb.y - ca.y), ca.yaw + fa * dyaw)
            out.append(ci @ s.local)
        return out

    def trajectory(self, frame: str = "robot") -> list[tuple[str, Pose2]]:
        """(timestamp text, pose) per scan; ``frame="laser"`` composes each scan's laser offset."""
        if frame not in ("robot", "laser"):
            raise ValueError(f"frame must be 'robot' or 'laser', got {frame!r}")
        ps = self.poses
        if frame == "laser":
            ps = [p @ s.laser_offset for p, s in zip(ps, self.scans, strict=True)]
        return [(s.timestamp_text, p) for s, p in zip(self.scans, ps, strict=True)]

    def occupancy(
        self, resolution: float | None = None, margin: float = 1.0, spec: GridSpec | None = None
    ) -> tuple[GridSpec, npt.NDArray[np.int8]]:
        """The robot map from the current node poses: (spec, int8 ROS values -1/0..100).

        The spec covers every beam (+ ``margin``) at ``resolution`` (default the config's), or is
        the given ``spec`` (beams outside it are clipped), so other layers can share one grid.
        """
        c = self.config
        res = float(resolution if resolution is not None else c.local.resolution)
        g = self.node_poses()
        if not g:
            out_spec = spec or GridSpec(res, 1, 1, (0.0, 0.0, 0.0))
            return out_spec, np.full(out_spec.shape, -1, dtype=np.int8)
        ends, origins, hits = [], [], []
        for gp, n in zip(g, self.nodes, strict=True):
            o = gp.apply(np.array([n.sensor]))[0]
            for arr, h in ((n.points, True), (n.frees, False)):
                if len(arr):
                    ends.append(gp.apply(arr))
                    origins.append(np.broadcast_to(o, (len(arr), 2)))
                    hits.append(np.full(len(arr), h))
        E = np.concatenate(ends)
        O = np.concatenate(origins)
        H = np.concatenate(hits)
        allp = np.concatenate([E, O])
        bbox = (
            float(allp[:, 0].min()),
            float(allp[:, 1].min()),
            float(allp[:, 0].max()),
            float(allp[:, 1].max()),
        )
        if spec is None:
            spec = GridSpec.covering(bbox, res, margin)
        layer = OccupancyLayer(spec, LogOddsParams(p_hit=c.map.p_hit, p_miss=c.map.p_miss))
        layer.update_beams(O, E, H)
        return spec, layer.to_int8()

    def weak_matches(self) -> list[int]:
        """Scans whose local match scored far below the log's typical match: under the median
        by more than 5 robust standard deviations (1.4826 x the median absolute deviation)."""
        sc = np.asarray(self.match_scores, dtype=np.float64)
        ok = np.isfinite(sc)
        if ok.sum() < 20:
            return []
        med = float(np.median(sc[ok]))
        mad = 1.4826 * float(np.median(np.abs(sc[ok] - med)))
        return np.flatnonzero(ok & (sc < med - 5.0 * max(mad, 1e-3))).tolist()

    def report(self) -> dict[str, Any]:
        """What went right or wrong: loop closures kept and removed, the largest correction an
        optimisation made, weak matches, rejected odometry steps, and warnings in one line each.
        """
        removed = [self.graph.constraints[i] for i in self.graph.removed]
        big_m, big_yaw, big_node = self.graph.largest_correction
        weak = self.weak_matches()
        warnings: list[str] = []
        found = self.counts["loop_closures"]
        # a removed closure matters when it disagreed by more than two map cells: a smaller
        # disagreement is invisible in the map (a tail of the match noise, not another place)
        visible = 2.0 * self.config.local.resolution
        far = [i for i in self.graph.removed if self.removed_shift.get(i, math.inf) > visible]
        if far:
            scans = sorted({self.nodes[self.graph.constraints[i].b[1]].scan_index for i in far})
            worst = max(self.removed_shift.get(i, math.inf) for i in far)
            warnings.append(
                f"{len(far)} of {found} loop closures contradicted the rest of the map by more "
                f"than {visible:.2f} m (up to {worst:.2f} m) and were removed (around scans "
                f"{_ranges(scans)}): check the map there"
            )
        if big_node >= 0 and (big_m > 1.0 or big_yaw > math.radians(10.0)):
            warnings.append(
                f"one optimisation moved scan {self.nodes[big_node].scan_index} by {big_m:.2f} m "
                f"/ {math.degrees(big_yaw):.1f} deg: a large loop closed late, or a false one"
            )
        if len(weak) > 0.02 * max(len(self.scans), 1):
            warnings.append(
                f"{len(weak)} scans matched weakly (around scans {_ranges(weak)}): featureless "
                "or changing surroundings there"
            )
        return {
            "loop_closures_accepted": self.loop_closures,
            "loop_closures_removed": len(removed),
            "loop_closures_removed_beyond_2_cells": len(far),
            "loop_closure_removed_largest_shift_m": round(
                max(self.removed_shift.values(), default=0.0), 4
            ),
            "loop_matches_ambiguous": self.counts["loop_ambiguous"],
            "loop_matches_inconsistent": self.counts["loop_inconsistent"],
            "loop_searches": self.counts["loop_searches"],
            "largest_correction": {
                "m": round(big_m, 4),
                "deg": round(math.degrees(big_yaw), 3),
                "scan": self.nodes[big_node].scan_index if big_node >= 0 else None,
            },
            "weak_matches": {"count": len(weak), "scans": _ranges(weak)},
            "odometry_rejected": {
                "count": len(self.rejected_odometry),
                "scans": _ranges(self.rejected_odometry),
            },
            "suspicious_loop_closures": bool(far) or big_m > 1.0,
            "warnings": warnings,
        }

    def stats(self) -> dict[str, Any]:
        """Counts and timings of the run, as a JSON object (stats.json)."""
        return {
            "scans": len(self.scans),
            "inserted": len(self.nodes),
            "submaps": len(self.submaps),
            "loop_closures": self.loop_closures,
            "loop_closures_removed": self.counts["loop_removed"],
            "loop_searches": self.counts["loop_searches"],
            "optimizations": self.graph.optimizations,
            "scans_without_points": self.counts["no_points"],
            "scans_heading_from_odometry": self.counts["heading_from_odometry"],
            "odometry_trust": self._trust.summary(),
            "scans_odometry_rejected": self.counts["odom_rejected"],
            "timing_s": {k: round(v, 3) for k, v in self.timing.items()},
            "submap_bytes": int(sum(s.nbytes for s in self.submaps)),
            "report": self.report(),
        }
