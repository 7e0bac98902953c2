"""The patrol phase of the demo: A* legs on the merged costmap among moving people.

Each trial is one leg of the patrol loop (the next way point of ``robot.patrol``), planned by the
replanner (:mod:`augmap.nav.replan`) on the session's costmap. Every 0.1 s tick:

1. the world advances: pedestrians walk (:class:`~augmap.sim.agents.Pedestrians`; they stop
   while the robot stands in their way), scripted changes happen at their times;
2. the robot's LiDAR scan goes to SLAM (still running: the robot localises as it maps) and to
   the obstacle layer (nav2's obstacle_layer: returns the static map does not explain, marked
   and cleared by ray tracing, inflated into the costmap the planner uses, so a moved chair or
   a bag left behind is planned around);
3. the camera frame (at the detector's input resolution, a quarter of 640 x 480) goes through
   the ground-truth detector; people are placed on the map by exact pinhole projection of their
   mask pixels; together with compact LiDAR blobs (legs and bodies outside the camera's view)
   they are tracked (:mod:`augmap.nav.tracking`, constant-velocity Kalman); other detections
   feed the patrol's change monitor (:mod:`augmap.sim.events`);
4. tracks that are people (seen as such by the camera lately) or move are predicted; their
   predicted positions block cells of the dynamic layer and the replanner slows, pauses or
   replans when they meet the path (latency measured on every plan); a paused robot with a
   person within ``backup_distance`` backs away from them (nav2's BackUp recovery);
5. pure pursuit follows the path on the SLAM pose, and the fuzzy controller adds its wheel-speed
   changes for obstacles the costmap does not explain in the frontal 180 degrees;
6. ground truth judges: a collision is the robot's true footprint overlapping anything in the
   height band (glass included) or a person; an encounter is a person coming within
   ``encounter_distance``, avoided when it ends without touching the robot.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from augmap.geometry import Pose2, wrap_angle
from augmap.grid.spec import GridSpec
from augmap.sim.agents import PathFollower, Pedestrians, Polyline
from augmap.sim.events import ChangeMonitor, scripted_reported
from augmap.sim.mapping import (
    MappingConfig,
    MappingResult,
    camera_mount_matrix,
    detector_frame,
    intrinsics,
    make_detector,
    object_classes,
    scan_record,
)
from augmap.sim.sensors import CameraConfig, Crowd, Lidar2D, RgbdCamera, Scene
from augmap.sim.world import World


@dataclass(frozen=True)
class PatrolConfig:
    """Parameters of the patrol phase."""

    trials: int = 20
    speed: float = 0.45
    trial_timeout: float = 60.0
    camera_scale: int = 4
    lidar_people: bool = True
    give_way: bool = True
    backup_distance: float = 1.0
    backup_speed: float = 0.15
    change_period: float = 0.5
    encounter_distance: float = 1.2
    encounter_release: float = 1.6
    fuzzy_range: float = 1.2
    inflation_radius: float = 0.45
    replan_policy: str = "pause_then_replan"


@dataclass
class Trial:
    """One patrol trial: its goal, times, outcome and counts."""

    index: int
    goal: tuple[float, float]
    start_t: float
    end_t: float = math.nan
    reached: bool = False
    collisions: int = 0
    replans: int = 0
    note: str = ""
    path: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class PatrolResult:
    """The patrol phase's trials, encounters with people, replans and reported events."""

    trials: list[Trial]
    collisions: int
    encounters: int
    avoided: int
    replan_latencies: list[float]
    replans: int
    events: list[dict[str, Any]]
    event_counts: dict[str, int]
    scripted: list[dict[str, Any]]
    sim_time: float
    wall_time: float
    steps: int
    true_path: list[tuple[float, float, float]]
    people_paths: dict[str, list[tuple[float, float]]]
    dynamic: npt.NDArray[np.int8]
    fuzzy_activations: int
    decisions: dict[str, int]
    collision_log: list[dict[str, Any]] = field(default_factory=list)


class _Clearance:
    """Distance (m) from a point of the room to the nearest thing in the band (ground truth)."""

    def __init__(
        self, world: World, t: float, band: tuple[float, float], res: float = 0.02
    ) -> None:
        from scipy import ndimage

        self.spec = GridSpec.covering(world.bounds(0.3), res)
        gt = world.ground_truth(self.spec, t, band)
        blocked = (gt.occupancy == 100) | ~(gt.region | (gt.occupancy >= 0))
        self.dist = np.asarray(ndimage.distance_transform_edt(~blocked), dtype=np.float64) * res

    def at(self, x: float, y: float) -> float:
        c = self.spec.world_to_cell([[x, y]])[0]
        if not self.spec.contains(c)[0]:
            return 0.0
        return float(self.dist[c[1], c[0]])


def _visible_fn(
    frame_depth: npt.NDArray[np.float32],
    T_map_cam: npt.NDArray[np.float64],
    cam: CameraConfig,
    view: tuple[float, float],
    height: float = 0.35,
) -> Callable[[npt.NDArray[np.float64]], bool]:
    """Whether a map point (at ``height``) is in view with nothing nearer in the depth image."""
    inv = np.linalg.inv(T_map_cam)

    def visible(xy: npt.NDArray[np.float64]) -> bool:
        p = inv[:3, :3] @ np.array([xy[0], xy[1], height]) + inv[:3, 3]
        if p[2] <= 0:
            return False
        dist = float(np.linalg.norm(p))
        if not view[0] <= dist <= view[1]:
            return False
        u = int(round(cam.fx * p[0] / p[2] + cam.cx))
        v = int(round(cam.fy * p[1] / p[2] + cam.cy))
        if not (0 <= u < cam.width and 0 <= v < cam.height):
            return False
        d = float(frame_depth[v, u])
        return math.isfinite(d) and d >= p[2] - 0.25

    return visible


def run_patrol(  # noqa: C901 - one simulated time step per pass: sense, track, plan, act
    world: World,
    mres: MappingResult,
    session: Any,
    mcfg: MappingConfig,
    pcfg: PatrolConfig,
    seed: int = 0,
    progress: Callable[[float, str], None] | None = None,
    observe: Callable[..., None] | None = None,
) -> PatrolResult:
    """Run the patrol trials on the session's costmap (see the module docstring).

    ``observe(kind, t, payload)``, when given, is told at run time (mapping time plus patrol
    time) the clock (``"tick"``), each laser scan with the SLAM pose (``"scan"``), the tracked
    people (``"people"``) and each new plan (``"plan"``, its points), e.g. to record the run.
    """
    from augmap.nav.astar import AStarConfig, NoPathError
    from augmap.nav.fuzzy import FuzzyController, bearing_to_angle
    from augmap.nav.replan import ReplanConfig, Replanner, obstacles_from_tracker
    from augmap.nav.tracking import PeopleTracker
    from augmap.semantic.projection import project

    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed + 100)
    dt = mcfg.dt
    spec = mres.spec
    band = mcfg.band
    labels = mres.labels
    r_robot = world.robot.radius
    r_person = max((p.radius for p in world.people), default=0.22)
    from augmap.grid.occupancy import LogOddsParams, OccupancyLayer
    from augmap.merge.costmap import build_costmap

    static_cost = np.asarray(session.costmap(), dtype=np.uint8).copy()
    lethal_static = static_cost >= 253
    augmented = session.layer("augmented")
    keepout = session.keepout_mask()
    # the obstacle layer (nav2's obstacle_layer): LiDAR returns the static map does not explain,
    # marked and cleared by ray tracing, inflated into the costmap the planner uses
    obstacle_layer = OccupancyLayer(spec, LogOddsParams(p_hit=0.75, p_miss=0.35))
    live_mask = np.zeros(spec.shape, dtype=bool)
    live_cost = [static_cost]

    def costmap() -> npt.NDArray[np.uint8]:
        return live_cost[0]

    rcfg = ReplanConfig(person_radius=r_person + r_robot, n_sigma=1.5, policy=pcfg.replan_policy)  # type: ignore[arg-type]
    replanner = Replanner(spec, costmap, rcfg, AStarConfig(cost_weight=2.0))
    person_hits: dict[int, int] = {}
    person_seen: dict[int, float] = {}
    tracker = PeopleTracker()
    fuzzy = FuzzyController()
    monitor = ChangeMonitor()
    monitor.set_map([o for o in mres.fusion.objects() if o.area >= 0.03])
    cam_cfg = mcfg.camera.scaled(pcfg.camera_scale)
    camera = RgbdCamera(cam_cfg)
    intr = intrinsics(cam_cfg)
    mount = camera_mount_matrix(cam_cfg)
    lidar = Lidar2D(mcfg.lidar)
    detector = make_detector(mcfg.detector, [*object_classes(world), "person"], seed + 11)
    robot = mres.robot_agent
    mapper = mres.mapper
    est = mres.est_pose
    odom0 = world.robot.start
    t_slam = mres.sim_time
    changes = sorted(c.time for c in world.changes)
    next_change = 0
    scene = Scene.build(world, world.objects_at(0.0), labels=labels)
    clearance = _Clearance(world, 0.0, band)
    patrol = world.robot.patrol
    n = len(patrol)
    k0 = int(np.argmin([math.hypot(px - est.x, py - est.y) for px, py in patrol]))
    walkers = Pedestrians(world.people, give_way=pcfg.give_way)
    trials: list[Trial] = []
    true_path: list[tuple[float, float, float]] = []
    people_paths: dict[str, list[tuple[float, float]]] = {p.id: [] for p in world.people}
    in_contact: dict[int, bool] = {}
    encounter: dict[int, dict[str, bool]] = {}
    encounters = avoided = collisions = fuzzy_on = 0
    static_contact = False
    decisions: dict[str, int] = {}
    collision_log: list[dict[str, Any]] = []
    dynamic_snapshot = np.full(spec.shape, -1, dtype=np.int8)
    next_monitor = 0.0
    t = 0.0
    steps = 0
    for ti in range(pcfg.trials):
        goal = patrol[(k0 + 1 + ti) % n]
        trial = Trial(ti, goal, t)
        trials.append(trial)
        cur: Any = None
        follower: PathFollower | None = None
        try:
            cur = replanner.set_goal((est.x, est.y), goal, t)
            if observe is not None:
                observe("plan", t_slam + t, cur.points)
            follower = PathFollower(
                Polyline(cur.points), v_max=pcfg.speed, goal_tolerance=rcfg.goal_tolerance * 0.8
            )
        except NoPathError as e:  # the replanner retries on every tick
            trial.note = str(e)
        trial.replans = 0
        while t - trial.start_t < pcfg.trial_timeout:
            while next_change < len(changes) and changes[next_change] <= t:
                next_change += 1
                scene = Scene.build(world, world.objects_at(t), labels=labels)
                clearance = _Clearance(world, t, band)
            people_now = walkers.states()
            crowd = Crowd.of_states(world.people, people_now, labels)
            # -- sense
            scan = lidar.scan(scene, robot.pose, crowd, rng=rng, stamp=t_slam + t)
            est = mapper.add_scan(
                scan_record(scan, t_slam + t, odom0 @ robot.odom, mcfg.lidar.mount_x)
            )
            if observe is not None:
                observe("tick", t_slam + t)
                observe("scan", t_slam + t, (scan, est))
            frame = camera.capture(scene, robot.pose, crowd, rng=rng, stamp=t, colour=False)
            dets = detector.detect(detector_frame(frame, labels))
            people_xy: list[npt.NDArray[np.float64]] = []
            others: list[tuple[str, npt.NDArray[np.float64]]] = []
            for d in dets:
                pts = project(frame.depth, intr, est, mount, band=(band[0], 2.0), mask=d.mask)
                if len(pts) < 3:
                    continue
                xy = np.median(pts.xy, axis=0)
                if d.class_name == "person":
                    people_xy.append(xy)
                else:
                    others.append((d.class_name, xy))
            cam_people = np.asarray(people_xy, dtype=np.float64).reshape(-1, 2)
            meas = cam_people
            if pcfg.lidar_people:
                blobs = _lidar_blobs(scan, est, spec, lethal_static, mcfg.lidar.mount_x, r_person)
                if len(blobs) and len(cam_people):
                    near = np.min(np.linalg.norm(blobs[:, None] - cam_people[None], axis=2), axis=1)
                    blobs = blobs[near > 0.5]
                meas = np.vstack([cam_people, blobs])
            tracks = tracker.update(t, meas)
            if observe is not None:
                observe("people", t_slam + t, tracks)
            for tr in tracks:  # a person is reported when the camera has seen the track
                if len(cam_people) and np.min(np.hypot(*(cam_people - tr.position).T)) < 0.7:
                    person_hits[tr.id] = person_hits.get(tr.id, 0) + 1
                    person_seen[tr.id] = t
                    if person_hits[tr.id] >= 3:
                        monitor.person(t, tr.id, tr.position)
            # people (seen as such lately, or moving) are predicted; the rest is an obstacle
            movers = [
                tr
                for tr in tracks
                if tr.speed > 0.4
                or (person_hits.get(tr.id, 0) >= 3 and t - person_seen.get(tr.id, -1e9) <= 2.0)
            ]
            new_mask = _obstacle_update(
                obstacle_layer,
                scan,
                est,
                mcfg.lidar.mount_x,
                lethal_static,
                np.array([tr.position for tr in movers]),
            )
            if not np.array_equal(new_mask, live_mask):
                live_mask = new_mask
                live_cost[0] = (
                    build_costmap(
                        augmented,
                        spec,
                        session.costmap_params,
                        keepout=keepout,
                        obstacles=live_mask,
                    )
                    if live_mask.any()
                    else static_cost
                )
            if t >= next_monitor:
                next_monitor += pcfg.change_period
                T = camera.camera_pose(est)
                monitor.observe(t, others, _visible_fn(frame.depth, T, cam_cfg, monitor.view_range))
            # -- decide
            mover_ids = {tr.id for tr in movers}
            obstacles = [o for o in obstacles_from_tracker(tracker, t, rcfg) if o.id in mover_ids]
            dec = replanner.step(t, (est.x, est.y), obstacles)
            decisions[dec.action] = decisions.get(dec.action, 0) + 1
            if dec.action == "pause" and not (dynamic_snapshot >= 0).any():
                dynamic_snapshot = replanner.dynamic.to_int8(t)
            if dec.action == "arrived":
                trial.reached = True
                break
            if dec.action == "replan":
                trial.replans += 1
            if dec.path is not None and dec.path is not cur:
                cur = dec.path
                if observe is not None:
                    observe("plan", t_slam + t, cur.points)
                follower = PathFollower(
                    Polyline(cur.points), v_max=pcfg.speed, goal_tolerance=rcfg.goal_tolerance * 0.8
                )
            if follower is None or dec.action in ("pause", "blocked") or dec.speed_scale <= 0:
                vl = vr = _back_off(est, movers, live_cost[0], spec, pcfg)
                if vl != 0.0:
                    decisions["back_off"] = decisions.get("back_off", 0) + 1
            else:
                vl, vr = follower.command(est, dec.speed_scale)
                dist, ang = _unexpected_obstacle(
                    scan,
                    est,
                    spec,
                    live_cost[0] >= 253,
                    pcfg.fuzzy_range,
                    bearing_to_angle,
                    mcfg.lidar.mount_x,
                )
                if dist < pcfg.fuzzy_range:
                    fuzzy_on += 1
                    vl, vr = fuzzy.step(vl, vr, dist, ang, robot.params.max_wheel_speed)
            # -- act
            robot.step(vl, vr, dt)
            walkers.step(dt, (robot.pose.x, robot.pose.y), r_robot)
            t += dt
            steps += 1
            true_path.append((t, robot.pose.x, robot.pose.y))
            trial.path.append((robot.pose.x, robot.pose.y))
            # -- judge against the ground truth
            touching = clearance.at(robot.pose.x, robot.pose.y) < r_robot
            if touching and not static_contact:
                collisions += 1
                trial.collisions += 1
                collision_log.append(_collision(t, ti, "static", robot, est, dec, None))
            static_contact = touching
            for j, (p, st) in enumerate(zip(world.people, walkers.states(), strict=True)):
                if st is None:
                    continue
                people_paths[p.id].append((st[0], st[1]))
                d = math.hypot(st[0] - robot.pose.x, st[1] - robot.pose.y)
                contact = d < r_robot + p.radius
                if contact and not in_contact.get(j, False):
                    collisions += 1
                    trial.collisions += 1
                    collision_log.append(_collision(t, ti, p.id, robot, est, dec, st))
                    if j in encounter:
                        encounter[j]["collided"] = True
                in_contact[j] = contact
                if j not in encounter and d < pcfg.encounter_distance:
                    encounters += 1
                    encounter[j] = {"collided": contact}
                elif (
                    j in encounter
                    and d > pcfg.encounter_release
                    and not encounter.pop(j)["collided"]
                ):
                    avoided += 1
            if progress is not None:
                progress(
                    t,
                    f"patrol trial {ti + 1}/{pcfg.trials} t={t:5.1f}s "
                    f"reached {sum(tr.reached for tr in trials)} collisions {collisions}",
                )
        trial.end_t = t
    avoided += sum(1 for enc in encounter.values() if not enc["collided"])
    monitor.finish(t)
    objs = {o.id: o for o in world.all_objects()}
    scripted = scripted_reported(list(world.changes), objs, monitor.events)
    lat = [ev.latency_s for ev in replanner.events if ev.reason != "new goal"]
    return PatrolResult(
        trials,
        collisions,
        encounters,
        avoided,
        lat,
        len(lat),
        monitor.events,
        monitor.counts(),
        scripted,
        t,
        time.perf_counter() - wall0,
        steps,
        true_path,
        people_paths,
        dynamic_snapshot,
        fuzzy_on,
        decisions,
        collision_log,
    )


def _collision(
    t: float,
    trial: int,
    what: str,
    robot: Any,
    est: Pose2,
    dec: Any,
    person: tuple[float, float, float, float] | None,
) -> dict[str, Any]:
    """A record of one collision for the report."""
    v, _ = robot.velocity
    rec: dict[str, Any] = {
        "t": round(t, 2),
        "trial": trial + 1,
        "with": what,
        "x": round(robot.pose.x, 3),
        "y": round(robot.pose.y, 3),
        "est_error_m": round(math.hypot(est.x - robot.pose.x, est.y - robot.pose.y), 3),
        "speed": round(v, 3),
        "decision": dec.action if dec is not None else "-",
    }
    if person is not None:
        rec["person_x"], rec["person_y"] = round(person[0], 3), round(person[1], 3)
        rec["person_speed"] = round(math.hypot(person[2], person[3]), 2)
    return rec


def _unexpected_obstacle(
    scan: Any,
    est: Pose2,
    spec: GridSpec,
    lethal: npt.NDArray[np.bool_],
    max_range: float,
    to_angle: Any,
    mount_x: float = 0.0,
) -> tuple[float, float]:
    """Nearest LiDAR return in the frontal 180 degrees that the static map does not explain."""
    r = scan.ranges.astype(np.float64)
    a = scan.angle_min + np.arange(len(r)) * scan.angle_increment
    ok = np.isfinite(r) & (r > scan.range_min) & (r < max_range) & (np.abs(a) <= math.pi / 2)
    if not ok.any():
        return math.inf, 90.0
    local = np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], axis=1)
    pts = (est @ Pose2(mount_x, 0.0, 0.0)).apply(local)
    cells = spec.world_to_cell(pts)
    inside = spec.contains(cells)
    explained = np.zeros(len(pts), dtype=bool)
    explained[inside] = lethal[cells[inside, 1], cells[inside, 0]]
    if explained.all():
        return math.inf, 90.0
    rr, aa = r[ok][~explained], a[ok][~explained]
    i = int(np.argmin(rr))
    return float(rr[i]), float(np.clip(to_angle(wrap_angle(float(aa[i]))), 0.0, 180.0))


def _lidar_blobs(
    scan: Any,
    est: Pose2,
    spec: GridSpec,
    lethal: npt.NDArray[np.bool_],
    mount_x: float,
    person_radius: float,
    max_range: float = 6.0,
    min_points: int = 4,
    max_extent: float = 0.8,
) -> npt.NDArray[np.float64]:
    """Centres (N, 2) of compact groups of LiDAR returns the static map does not explain.

    Consecutive returns (in angle order) closer than 0.2 m form a group; a group of at least
    ``min_points`` returns spanning at most ``max_extent`` is a candidate person (legs or body
    at the scan height). Its centre is the returns' mean pushed back by ``0.6 * person_radius``
    along the ray, since a LiDAR sees only the near side of a body.
    """
    r = scan.ranges.astype(np.float64)
    a = scan.angle_min + np.arange(len(r)) * scan.angle_increment
    ok = np.isfinite(r) & (r > scan.range_min) & (r < max_range)
    if ok.sum() < min_points:
        return np.zeros((0, 2))
    sensor = est @ Pose2(mount_x, 0.0, 0.0)
    pts = sensor.apply(np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], axis=1))
    cells = spec.world_to_cell(pts)
    inside = spec.contains(cells)
    free = inside.copy()
    free[inside] = ~lethal[cells[inside, 1], cells[inside, 0]]
    idx = np.nonzero(free)[0]
    if len(idx) < min_points:
        return np.zeros((0, 2))
    p = pts[idx]
    gap = np.hypot(*np.diff(p, axis=0).T) > 0.2
    starts = np.concatenate([[0], np.nonzero(gap)[0] + 1])
    ends = np.concatenate([starts[1:], [len(p)]])
    out = []
    for s0, s1 in zip(starts, ends, strict=True):  # a handful of groups per scan
        if s1 - s0 < min_points:
            continue
        g = p[s0:s1]
        if float(np.hypot(*(g[-1] - g[0]))) > max_extent:
            continue
        c = g.mean(axis=0)
        ray = c - np.array([sensor.x, sensor.y])
        c = c + 0.6 * person_radius * ray / max(float(np.hypot(*ray)), 1e-6)
        out.append(c)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def _back_off(
    est: Pose2, tracks: list[Any], cost: npt.NDArray[np.uint8], spec: GridSpec, cfg: PatrolConfig
) -> float:
    """Wheel speed (both wheels) that backs the waiting robot away from a person too close.

    The recovery behaviour of a paused or blocked robot (as nav2's BackUp): when the nearest
    tracked person is within ``backup_distance``, drive straight (forwards or backwards, no
    turn) away from them, if the costmap 0.3 m that way is free; 0 otherwise.
    """
    if not tracks:
        return 0.0
    pos = np.array([tr.position for tr in tracks])
    d = np.hypot(pos[:, 0] - est.x, pos[:, 1] - est.y)
    k = int(np.argmin(d))
    if d[k] >= cfg.backup_distance or d[k] < 1e-6:
        return 0.0
    ux, uy = (est.x - pos[k, 0]) / d[k], (est.y - pos[k, 1]) / d[k]
    along = math.cos(est.yaw) * ux + math.sin(est.yaw) * uy
    if abs(along) < 0.3:
        return 0.0
    sign = 1.0 if along > 0 else -1.0
    probe = spec.world_to_cell(
        [[est.x + sign * 0.3 * math.cos(est.yaw), est.y + sign * 0.3 * math.sin(est.yaw)]]
    )[0]
    if not spec.contains(probe)[0] or cost[probe[1], probe[0]] >= 253:
        return 0.0
    return sign * cfg.backup_speed


def _obstacle_update(
    layer: Any,
    scan: Any,
    est: Pose2,
    mount_x: float,
    lethal: npt.NDArray[np.bool_],
    people: npt.NDArray[np.float64],
    max_range: float = 4.0,
    people_radius: float = 0.6,
    footprint: float = 0.3,
) -> npt.NDArray[np.bool_]:
    """Insert a scan into the obstacle layer; return the live obstacle cells.

    Live obstacles are the layer's occupied cells that the static costmap does not already
    block and that are not within ``people_radius`` of a tracked person (people are handled by
    prediction, not by the obstacle layer). Cells under the robot's footprint (``footprint``
    metres around it) are cleared, as nav2's obstacle layer does: the robot stands there.
    """
    r = scan.ranges.astype(np.float64)
    rr = np.where(np.isfinite(r), r, np.inf)
    clipped = np.minimum(rr, max_range)
    hits = np.isfinite(rr) & (rr <= max_range) & (rr > scan.range_min)
    valid = ~np.isnan(r) & ((rr > scan.range_min) | ~np.isfinite(rr))
    a = scan.angle_min + np.arange(len(r)) * scan.angle_increment
    sensor = est @ Pose2(mount_x, 0.0, 0.0)
    ends = sensor.apply(np.stack([clipped * np.cos(a), clipped * np.sin(a)], axis=1))
    layer.update_beams(np.array([sensor.x, sensor.y]), ends[valid], hits[valid])
    spec = layer.spec
    win = spec.window((est.x - footprint, est.y - footprint, est.x + footprint, est.y + footprint))
    if not win.empty:
        iy, ix = np.mgrid[win.iy0 : win.iy1, win.ix0 : win.ix1]
        c = spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
        under = np.hypot(c[:, 0] - est.x, c[:, 1] - est.y) <= footprint
        sub = layer.logodds[win.slices].reshape(-1)
        sub[under] = np.minimum(sub[under], np.float32(layer.params.l_min))
        layer.logodds[win.slices] = sub.reshape(win.height, win.width)
    mask = (layer.probability() > 0.7) & ~lethal
    if len(people) and mask.any():
        iy, ix = np.nonzero(mask)
        xy = layer.spec.cell_to_world(np.stack([ix, iy], axis=1))
        d = np.min(np.linalg.norm(xy[:, None, :] - people[None, :, :2], axis=2), axis=1)
        near = d < people_radius
        mask[iy[near], ix[near]] = False
    return np.asarray(mask)
