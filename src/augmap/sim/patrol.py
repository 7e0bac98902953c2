"""The patrol phase of the demo: A* legs on the merged costmap among moving people and vehicles.

(Over 800 lines on purpose: one simulated time step, sense, track, plan, yield, act and judge,
and the evidence a collision records, read in the order they happen.)

Each trial is one leg of the patrol loop (the next way point of ``robot.patrol``), planned by the
replanner (:mod:`augmap.nav.replan`) on the session's costmap. Every 0.1 s tick:

1. the world advances: people and vehicles move (:class:`~augmap.sim.agents.Pedestrians`:
   people steer around the robot, each other and vehicles; drivers brake), scripted changes
   happen at their times;
2. the robot's LiDAR scan goes to SLAM (still running: the robot localises as it maps) and to
   the obstacle layer (nav2's obstacle_layer: returns the static map does not explain, marked
   and cleared by ray tracing); the depth image goes to a timed obstacle layer
   (:class:`~augmap.nav.obstacles.TimedObstacleLayer`: what stands between the floor and the
   robot's top, and holes in the floor, for ``camera_obstacle_lifetime`` seconds), so an
   obstacle below the scan plane (an empty pallet left in an aisle) is planned around; both
   are inflated into the costmap the planner uses;
3. the camera frame (at the detector's input resolution, a quarter of 640 x 480) goes through
   the ground-truth detector; people and vehicles are placed on the map by exact pinhole
   projection of their mask pixels, with a body radius from the mask's extent; together with
   compact LiDAR blobs (legs and bodies outside the camera's view) they are tracked
   (:mod:`augmap.nav.tracking`, constant-velocity Kalman); each track keeps its own radius;
   other detections feed the patrol's change monitor (:mod:`augmap.sim.events`);
4. tracks that are people or vehicles (seen as such by the camera lately) or move are
   predicted; their predicted positions, grown by each one's own radius, block cells of the
   dynamic layer and the replanner slows, pauses or replans when they meet the path (latency
   measured on every plan). A robot that is paused or blocked while it stands in someone's
   lane gives way (:mod:`augmap.nav.yielding`): it drives, through known free space only, to
   the nearest place out of that lane, waits there until the lane is clear and replans;
5. pure pursuit follows the path on the SLAM pose, and the fuzzy controller adds its wheel-speed
   changes for obstacles the costmap does not explain in the frontal 180 degrees;
6. ground truth judges: a collision is the robot's true footprint overlapping anything in the
   height band (glass included), a hole in the floor, a person or a vehicle; each one is
   recorded with its evidence (what was hit, the plan and the decision of that tick, a
   picture). An encounter is a person or vehicle coming within ``encounter_distance`` of the
   robot (between the bodies' edges), avoided when it ends without touching the robot.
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
from augmap.sim.agents import ClearanceField, PathFollower, Pedestrians, Polyline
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

PERSON_MAX_RADIUS = 0.35  # m: a broad adult with a bag or a coat (shoulder width ~0.5 m)


@dataclass(frozen=True)
class PatrolConfig:
    """Parameters of the patrol phase."""

    trials: int = 20
    speed: float = 0.45
    trial_timeout: float = 60.0
    camera_scale: int = 4
    lidar_people: bool = True
    give_way: bool = True
    yield_way: bool = True
    yield_speed: float = 0.3
    yield_wait: float = 8.0
    camera_obstacles: bool = True
    camera_obstacle_lifetime: float = 20.0
    change_period: float = 0.5
    encounter_distance: float = 1.0
    encounter_release: float = 1.4
    fuzzy_range: float = 1.2
    inflation_radius: float = 0.45
    replan_policy: str = "pause_then_replan"
    collision_pictures: bool = True
    collision_monitor: bool = True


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
    tick_ms: list[float] = field(default_factory=list)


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


def what_was_hit(world: World, t: float, x: float, y: float, radius: float) -> dict[str, str]:
    """What a footprint (a disc) at (x, y) touches in the ground truth at patrol time t:
    ``{"kind": wall | glass | object | hole | outside, "id": ..., "class": ...}`` (nearest)."""
    from shapely.geometry import Point

    disc = Point(x, y).buffer(radius, quad_segs=16)
    best: tuple[float, dict[str, str]] | None = None

    def consider(shape: Any, info: dict[str, str]) -> None:
        nonlocal best
        if shape.is_empty:
            return
        d = float(shape.distance(Point(x, y)))
        if shape.intersects(disc) and (best is None or d < best[0]):
            best = (d, info)

    for h in world.holes:
        consider(h.polygon(), {"kind": "hole", "id": h.id, "class": "hole"})
    for o in world.objects_at(t):
        kind = "glass" if o.material == "glass" else "object"
        consider(o.footprint(), {"kind": kind, "id": o.id, "class": o.cls})
    from augmap.sim.world import _rect

    for w in world.walls():
        pose, size = w.box()
        kind = "glass" if w.material == "glass" else "wall"
        consider(_rect(pose, size[0], size[1]), {"kind": kind, "id": "wall", "class": "wall"})
    if best is None and not world.interior().contains(disc):
        consider(disc, {"kind": "outside", "id": "-", "class": "-"})
    return best[1] if best is not None else {"kind": "object", "id": "?", "class": "?"}


def _sub_spec(spec: GridSpec, win: Any) -> GridSpec:
    r = spec.resolution
    ox, oy, _ = spec.origin
    return GridSpec(r, win.width, win.height, (ox + win.ix0 * r, oy + win.iy0 * r, 0.0))


def collision_picture(
    path: Any,
    spec: GridSpec,
    cost: npt.NDArray[np.uint8],
    truth: npt.NDArray[np.bool_],
    rec: dict[str, Any],
    plan: npt.NDArray[np.float64] | None,
    bodies: list[tuple[npt.NDArray[np.float64], float]],
    tracks: list[tuple[npt.NDArray[np.float64], float]],
    robot_radius: float,
    yield_goal: tuple[float, float] | None,
) -> Any:
    """A picture of one collision: the costmap the robot planned on around it, the true
    obstacles (red), the plan (blue), the robot's true footprint (green) and SLAM pose, the
    people and vehicles (true bodies, magenta) and the tracked ones (orange)."""
    from augmap.grid.render import MapPicture

    x, y = rec["x"], rec["y"]
    win = spec.window((x - 3.0, y - 3.0, x + 3.0, y + 3.0))
    sub = _sub_spec(spec, win)
    pic = MapPicture.of_costmap(sub, cost[win.slices], scale=4)
    pic.tint(truth[win.slices], (220, 30, 30), 0.45, label="true obstacles")
    if plan is not None and len(plan) > 1:
        pic.path(plan, (0, 110, 255), 2, label="plan")
    for centres, r in bodies:
        for c in centres:
            pic.polygon(_circle(c, r), outline=(200, 0, 200), label="people, vehicles (truth)")
    for c, r in tracks:
        pic.polygon(_circle(c, r), outline=(255, 140, 0), label="tracked movers")
    pic.polygon(
        _circle((x, y), robot_radius),
        outline=(0, 170, 0),
        fill=(0, 170, 0),
        label="robot (truth)",
    )
    pic.pose(rec["est_x"], rec["est_y"], rec["est_yaw"], (0, 90, 0), 0.4, label="SLAM pose")
    if yield_goal is not None:
        pic.point(yield_goal, (0, 200, 200), 4, label="place to give way")
    pic.title(
        f"t={rec['t']:.1f} s hit {rec['kind']} {rec['with']} ({rec['decision']}, "
        f"{rec['speed']:+.2f} m/s)",
        12,
    )
    return pic.save(path)


def _circle(c: Any, r: float, n: int = 24) -> npt.NDArray[np.float64]:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)], axis=1)


@dataclass
class _Yield:
    """The robot's giving-way manoeuvre in progress."""

    goal: tuple[float, float]
    since: float
    follower: PathFollower | None
    arrived: bool = False
    reason: str = ""


def run_patrol(  # noqa: C901 - one simulated time step per pass: sense, track, plan, act
    world: World,
    mres: MappingResult,
    session: Any,
    mcfg: MappingConfig,
    pcfg: PatrolConfig,
    seed: int = 0,
    progress: Callable[[float, str], None] | None = None,
    out_dir: Any = None,
    trace: list[dict[str, Any]] | None = None,
    observe: Callable[..., None] | None = None,
) -> PatrolResult:
    """Run the patrol trials on the session's costmap (see the module docstring).

    ``out_dir``: where collision pictures go (``collision_N.png``) and pictures of the trials
    that did not reach their goal (``trial_N.png``); none when None. ``trace``: when given, one
    dict per tick is appended (time, true and estimated pose, decision, tracked movers).
    ``observe(kind, t, payload)``, when given, is told at run time (mapping time plus patrol
    time) the clock (``"tick"``), each laser scan with the SLAM pose (``"scan"``), the tracked
    people (``"people"``) and each new plan (``"plan"``, its points), e.g. to record the run.
    """
    from pathlib import Path

    from augmap.grid.occupancy import LogOddsParams, OccupancyLayer
    from augmap.merge.costmap import build_costmap
    from augmap.nav.astar import AStarConfig, AStarPlanner, NoPathError
    from augmap.nav.fuzzy import FuzzyController, bearing_to_angle
    from augmap.nav.obstacles import TimedObstacleLayer, TimedObstacleParams
    from augmap.nav.replan import ReplanConfig, Replanner, obstacles_from_tracker
    from augmap.nav.tracking import PeopleTracker
    from augmap.nav.yielding import Mover, YieldConfig, in_the_way, yield_spot
    from augmap.semantic.projection import project

    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed + 100)
    dt = mcfg.dt
    spec = mres.spec
    band = mcfg.band
    labels = mres.labels
    r_robot = world.robot.radius
    r_person = 0.25  # a body's radius until its detections measure it
    mover_classes = {"person", *(v.cls for v in world.vehicles)}
    static_cost = np.asarray(session.costmap(), dtype=np.uint8).copy()
    lethal_static = static_cost >= 253
    augmented = session.layer("augmented")
    keepout = session.keepout_mask()
    # the obstacle layer (nav2's obstacle_layer): LiDAR returns the static map does not explain,
    # marked and cleared by ray tracing, inflated into the costmap the planner uses
    obstacle_layer = OccupancyLayer(spec, LogOddsParams(p_hit=0.75, p_miss=0.35))
    camera_layer = TimedObstacleLayer(
        spec,
        TimedObstacleParams(z_max=band[1], lifetime=pcfg.camera_obstacle_lifetime),
    )
    live_mask = np.zeros(spec.shape, dtype=bool)
    live_cost = [static_cost]

    def costmap() -> npt.NDArray[np.uint8]:
        return live_cost[0]

    rcfg = ReplanConfig(person_radius=r_person + r_robot, n_sigma=1.5, policy=pcfg.replan_policy)  # type: ignore[arg-type]
    replanner = Replanner(spec, costmap, rcfg, AStarConfig(cost_weight=2.0))
    yield_planner = AStarPlanner(AStarConfig(cost_weight=2.0))
    from augmap.nav.safety import CollisionMonitor, MonitorConfig

    monitor_cfg = MonitorConfig()
    safety = CollisionMonitor(r_robot, monitor_cfg)
    ycfg = YieldConfig()
    person_hits: dict[int, int] = {}
    person_seen: dict[int, float] = {}
    track_radius: dict[int, float] = {}
    track_cls: dict[int, str] = {}  # the class the camera last gave a track
    track_heading: dict[int, float] = {}
    tracker = PeopleTracker()
    fuzzy = FuzzyController()
    monitor = ChangeMonitor()
    from augmap.merge.objects import ObjectAction, action_for

    changeable = {
        c
        for c in object_classes(world)
        if c not in mover_classes
        and action_for(c) in (ObjectAction.OCCUPY, ObjectAction.FREE, ObjectAction.KEEPOUT)
    }
    monitor.set_map([o for o in mres.fusion.objects() if o.area >= 0.03])
    cam_cfg = mcfg.camera.scaled(pcfg.camera_scale)
    camera = RgbdCamera(cam_cfg)
    intr = intrinsics(cam_cfg)
    mount = camera_mount_matrix(cam_cfg)
    lidar = Lidar2D(mcfg.lidar)
    detector = make_detector(
        mcfg.detector, [*object_classes(world), *sorted(mover_classes)], seed + 11
    )
    robot = mres.robot_agent
    mapper = mres.mapper
    est = mres.est_pose
    odom0 = world.robot.start
    t_slam = mres.sim_time
    changes = sorted(c.time for c in world.changes)
    next_change = 0
    scene = Scene.build(world, world.objects_at(0.0), labels=labels)
    clearance = ClearanceField(world, 0.0, band)
    truth_mask = world.ground_truth(spec, 0.0, band).occupancy == 100
    patrol = world.robot.patrol
    n = len(patrol)
    k0 = int(np.argmin([math.hypot(px - est.x, py - est.y) for px, py in patrol]))
    agents = world.agents
    walkers = Pedestrians(agents, give_way=pcfg.give_way, field=clearance)
    trials: list[Trial] = []
    true_path: list[tuple[float, float, float]] = []
    people_paths: dict[str, list[tuple[float, float]]] = {p.id: [] for p in agents}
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
    pics = Path(out_dir) if out_dir is not None and pcfg.collision_pictures else None
    tick_ms: list[float] = []
    for ti in range(pcfg.trials):
        goal = patrol[(k0 + 1 + ti) % n]
        trial = Trial(ti, goal, t)
        trials.append(trial)
        cur: Any = None
        follower: PathFollower | None = None
        giving: _Yield | None = None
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
        # a long leg gets the time it needs: its planned length at the patrol speed, with room
        # for waiting and going around
        timeout = pcfg.trial_timeout
        if cur is not None:
            timeout = max(timeout, 2.5 * cur.length_m / pcfg.speed + 20.0)
        while t - trial.start_t < timeout:
            while next_change < len(changes) and changes[next_change] <= t:
                next_change += 1
                scene = Scene.build(world, world.objects_at(t), labels=labels)
                clearance = ClearanceField(world, t, band)
                walkers.field = clearance
                truth_mask = world.ground_truth(spec, t, band).occupancy == 100
            people_now = walkers.states()
            crowd = Crowd.of_states(agents, people_now, labels, walkers.headings())
            # -- the simulator renders the sensors
            scan = lidar.scan(scene, robot.pose, crowd, rng=rng, stamp=t_slam + t)
            if observe is not None:
                observe("tick", t_slam + t)
            frame = camera.capture(scene, robot.pose, crowd, rng=rng, stamp=t, colour=False)
            # -- the robot's loop starts here: SLAM, detection, tracking, costmap, planning
            tick0 = time.perf_counter()
            est = mapper.add_scan(
                scan_record(scan, t_slam + t, odom0 @ robot.odom, mcfg.lidar.mount_x)
            )
            if observe is not None:
                observe("scan", t_slam + t, (scan, est))
            dets = detector.detect(detector_frame(frame, labels))
            movers_xy: list[npt.NDArray[np.float64]] = []
            movers_r: list[float] = []
            movers_cls: list[str] = []
            others: list[tuple[str, npt.NDArray[np.float64]]] = []
            body_mask = np.zeros(frame.depth.shape, dtype=bool)
            cam_xy = np.array([est.x, est.y])
            for d in dets:
                if d.class_name in mover_classes:
                    body_mask |= np.asarray(d.mask, dtype=bool)
                pts = project(frame.depth, intr, est, mount, band=(band[0], 2.0), mask=d.mask)
                if len(pts) < 3:
                    continue
                xy = np.median(pts.xy, axis=0)
                if d.class_name in mover_classes:
                    r_est = _body_radius(pts.xy, d.class_name)
                    ray = xy - cam_xy
                    xy = xy + 0.6 * r_est * ray / max(float(np.hypot(*ray)), 1e-6)
                    movers_xy.append(xy)
                    movers_r.append(r_est)
                    movers_cls.append(d.class_name)
                else:
                    others.append((d.class_name, xy))
            cam_people = np.asarray(movers_xy, dtype=np.float64).reshape(-1, 2)
            meas = cam_people
            meas_r = list(movers_r)
            if pcfg.lidar_people:
                blobs, blob_r = _lidar_blobs(
                    scan, est, spec, lethal_static, mcfg.lidar.mount_x, r_person
                )
                if len(blobs) and len(cam_people):
                    near = np.min(np.linalg.norm(blobs[:, None] - cam_people[None], axis=2), axis=1)
                    keep = near > 0.5 + np.asarray(blob_r)
                    blobs, blob_r = blobs[keep], [r for r, k in zip(blob_r, keep, strict=True) if k]
                meas = np.vstack([cam_people, blobs])
                meas_r += list(blob_r)
            tracks = tracker.update(t, meas)
            if observe is not None:
                observe("people", t_slam + t, tracks)
            for tr in tracks:  # a person is reported when the camera has seen the track
                if len(meas):
                    dd = np.hypot(*(meas - tr.position).T)
                    j = int(np.argmin(dd))
                    if dd[j] < 0.8 + meas_r[j]:
                        m_r = meas_r[j]
                        if track_cls.get(tr.id) == "person":
                            # a body the camera saw as a person is a person's size, whatever a
                            # LiDAR group around it (a person beside a chair, two people) spans
                            m_r = min(m_r, PERSON_MAX_RADIUS)
                        r_old = track_radius.get(tr.id, m_r)
                        track_radius[tr.id] = m_r if m_r > r_old else 0.9 * r_old + 0.1 * m_r
                if tr.speed > 0.3:
                    track_heading[tr.id] = math.atan2(tr.velocity[1], tr.velocity[0])
                if len(cam_people):
                    dc = np.hypot(*(cam_people - tr.position).T)
                    j = int(np.argmin(dc))
                    if dc[j] < 0.7 + movers_r[j]:
                        person_hits[tr.id] = person_hits.get(tr.id, 0) + 1
                        person_seen[tr.id] = t
                        track_cls[tr.id] = movers_cls[j]
                        if movers_cls[j] == "person":
                            track_radius[tr.id] = min(
                                track_radius.get(tr.id, r_person), PERSON_MAX_RADIUS
                            )
                        if person_hits[tr.id] >= 3 and movers_cls[j] == "person":
                            monitor.person(t, tr.id, tr.position)
            # people and vehicles (seen as such lately, or moving) are predicted
            movers = [
                tr
                for tr in tracks
                if tr.speed > 0.4
                or (person_hits.get(tr.id, 0) >= 3 and t - person_seen.get(tr.id, -1e9) <= 2.0)
            ]
            mover_xy = np.array([tr.position for tr in movers]).reshape(-1, 2)
            mover_r = np.array([track_radius.get(tr.id, r_person) for tr in movers])
            new_mask = _obstacle_update(
                obstacle_layer, scan, est, mcfg.lidar.mount_x, lethal_static, mover_xy, mover_r
            )
            pts_all = project(frame.depth, intr, est, mount, max_range=4.0)
            in_band = (pts_all.z >= camera_layer.params.z_min) & (pts_all.z <= band[1])
            depth_xy = pts_all.xy[in_band & (np.hypot(*(pts_all.xy - cam_xy).T) < 2.0)]
            if pcfg.camera_obstacles:
                off_body = ~body_mask.reshape(-1)[pts_all.pixel]
                pts3 = _Points(pts_all.xy[off_body], pts_all.z[off_body])
                if len(pts3):
                    # what the tracker follows (people, vehicles, anything moving) is handled by
                    # prediction, not by the obstacle layer: drop the points on or near it
                    xyz = np.column_stack([pts3.xy, pts3.z])
                    centres = [tr.position for tr in tracker.tracks] + list(meas)
                    if centres:
                        cxy = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
                        crad = np.array(
                            [track_radius.get(tr.id, r_person) for tr in tracker.tracks]
                            + list(meas_r)
                        )
                        near = np.zeros(len(xyz), dtype=bool)
                        for (cx, cy), cr in zip(cxy, crad, strict=True):
                            near |= np.hypot(xyz[:, 0] - cx, xyz[:, 1] - cy) < cr + 0.4
                        xyz = xyz[~near]
                    camera_layer.add_points(t, xyz, sensor_xy=(est.x, est.y))
                cam_mask = camera_layer.mask(t) & ~lethal_static
                _clear_near(cam_mask, spec, est, 0.3)
                _clear_movers(cam_mask, spec, mover_xy, mover_r + 0.2)
                new_mask = new_mask | cam_mask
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
                # the class -> action table decides what can change: structure (walls, floor,
                # windows: ignore) and movers (dynamic) never make change reports
                placed = [(c, xy) for c, xy in others if c in changeable]
                monitor.observe(t, placed, _visible_fn(frame.depth, T, cam_cfg, monitor.view_range))
            # -- decide
            mover_ids = {tr.id for tr in movers}
            radii = {tid: r + r_robot for tid, r in track_radius.items()}
            obstacles = [
                o for o in obstacles_from_tracker(tracker, t, rcfg, radii) if o.id in mover_ids
            ]
            dec = replanner.step(t, (est.x, est.y), obstacles)
            decisions[dec.action] = decisions.get(dec.action, 0) + 1
            if dec.action == "pause" and not (dynamic_snapshot >= 0).any():
                dynamic_snapshot = replanner.dynamic.to_int8(t)
            if dec.action == "arrived" and giving is None:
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
            # -- give way: out of the lane of whoever the robot is blocking
            mv = [
                Mover(
                    (float(tr.position[0]), float(tr.position[1])),
                    (float(tr.velocity[0]), float(tr.velocity[1])),
                    float(track_radius.get(tr.id, r_person)),
                    track_heading.get(
                        tr.id, math.atan2(est.y - tr.position[1], est.x - tr.position[0])
                    ),
                )
                for tr in movers
            ]
            stopped = follower is None or dec.action in ("pause", "blocked") or dec.speed_scale <= 0
            if pcfg.yield_way and giving is None and stopped and mv:
                blocking = in_the_way((est.x, est.y), r_robot, mv, ycfg, live_cost[0], spec)
                if blocking:
                    spot = yield_spot(live_cost[0], spec, (est.x, est.y), r_robot, mv, ycfg)
                    if spot is not None and spot[1] > 0.1:
                        giving = _start_yield(
                            yield_planner, live_cost[0], spec, est, spot[0], t, pcfg
                        )
                        if giving is not None:
                            decisions["give_way"] = decisions.get("give_way", 0) + 1
            if giving is not None:
                # done once out of everyone's lane and the way on is clear (or waited enough)
                blocking_now = (
                    in_the_way((est.x, est.y), r_robot, mv, ycfg, live_cost[0], spec) if mv else []
                )
                way_clear = dec.action in ("continue", "slow", "replan")
                done = (
                    (not blocking_now and (giving.arrived or way_clear) and way_clear)
                    or not mv
                    or t - giving.since > pcfg.yield_wait
                )
                if done:
                    giving = None
                    d2 = replanner._replan(
                        t, np.array([est.x, est.y]), "gave way: the lane is clear", True
                    )
                    if d2.path is not None:
                        cur = d2.path
                        if observe is not None:
                            observe("plan", t_slam + t, cur.points)
                        follower = PathFollower(
                            Polyline(cur.points),
                            v_max=pcfg.speed,
                            goal_tolerance=rcfg.goal_tolerance * 0.8,
                        )
                    dec = d2
            if giving is not None:
                decision_name = "give_way"
                gf = giving.follower
                if gf is None or gf.done(est):
                    giving.arrived = True
                    vl = vr = 0.0
                else:
                    vl, vr = gf.command(est, 1.0)
                    # never into a person: stop when a mover is right ahead
                    if _mover_ahead(est, mover_xy, mover_r, r_robot, vl + vr >= 0):
                        vl = vr = 0.0
            elif stopped:
                decision_name = dec.action
                vl = vr = 0.0
            else:
                decision_name = dec.action
                vl, vr = follower.command(est, dec.speed_scale)  # type: ignore[union-attr]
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
                    decision_name = f"{dec.action}+fuzzy"
                    vl, vr = fuzzy.step(vl, vr, dist, ang, robot.params.max_wheel_speed)
            # -- the collision monitor: raw sensor points and the map's lethal cells
            if pcfg.collision_monitor and (vl != 0.0 or vr != 0.0):
                pts_now = np.vstack(
                    [
                        scan_points(scan, est, mcfg.lidar.mount_x),
                        depth_xy,
                        _lethal_near(live_cost[0], spec, est, monitor_cfg.reach),
                    ]
                )
                vl, vr, verdict = safety.limit(est, vl, vr, robot.params.wheel_base, pts_now)
                if verdict.scale < 1.0:
                    decisions["monitor_slow" if verdict.scale > 0 else "monitor_stop"] = (
                        decisions.get("monitor_slow" if verdict.scale > 0 else "monitor_stop", 0)
                        + 1
                    )
                    if verdict.scale == 0.0:
                        decision_name = f"{decision_name}+stop"
            tick_ms.append((time.perf_counter() - tick0) * 1000.0)
            if trace is not None:
                trace.append(
                    {
                        "t": round(t, 2),
                        "trial": ti + 1,
                        "x": round(robot.pose.x, 2),
                        "y": round(robot.pose.y, 2),
                        "decision": decision_name,
                        "reason": dec.reason,
                        "conflict": dec.conflict_distance,
                        "giving": giving.goal if giving is not None else None,
                        "movers": [
                            (round(float(a[0]), 2), round(float(a[1]), 2), round(float(r), 2))
                            for a, r in zip(mover_xy, mover_r, strict=True)
                        ],
                        "people": [
                            None if q is None else (round(q[0], 2), round(q[1], 2))
                            for q in people_now
                        ],
                        "live": int(live_mask.sum()),
                    }
                )
            # -- act
            robot.step(vl, vr, dt)
            v_lin, _ = robot.velocity
            rvel = (v_lin * math.cos(robot.pose.yaw), v_lin * math.sin(robot.pose.yaw))
            walkers.step(dt, (robot.pose.x, robot.pose.y), r_robot, rvel)
            t += dt
            steps += 1
            true_path.append((t, robot.pose.x, robot.pose.y))
            trial.path.append((robot.pose.x, robot.pose.y))

            # -- judge against the ground truth
            plan_pts = (
                giving.follower.path.points
                if giving is not None and giving.follower is not None
                else (cur.points if cur is not None else None)
            )
            evidence = {
                "pics": pics,
                "spec": spec,
                "cost": live_cost[0],
                "truth": truth_mask,
                "plan": plan_pts,
                "bodies": [b for b in walkers.bodies() if b is not None],
                "tracks": list(zip(mover_xy, mover_r, strict=True)),
                "r_robot": r_robot,
                "yield_goal": giving.goal if giving is not None else None,
            }
            base = (t, ti, robot, est, dec, decision_name)
            touching = clearance.at(robot.pose.x, robot.pose.y) < r_robot
            if touching and not static_contact:
                collisions += 1
                trial.collisions += 1
                hit = what_was_hit(world, t, robot.pose.x, robot.pose.y, r_robot + 0.01)
                _record(
                    collision_log, base, hit["id"], hit["kind"], {"class": hit["class"]}, evidence
                )
            static_contact = touching
            for j, (p, body) in enumerate(zip(agents, walkers.bodies(), strict=True)):
                st = walkers.states()[j]
                if body is None or st is None:
                    continue
                people_paths[p.id].append((st[0], st[1]))
                disc_xy, rad = body
                d = float(
                    np.min(np.hypot(disc_xy[:, 0] - robot.pose.x, disc_xy[:, 1] - robot.pose.y))
                )
                gap = d - rad - r_robot
                contact = gap < 0
                if contact and not in_contact.get(j, False):
                    collisions += 1
                    trial.collisions += 1
                    _record(
                        collision_log,
                        base,
                        p.id,
                        p.kind,
                        {
                            "class": p.cls,
                            "agent_x": round(st[0], 3),
                            "agent_y": round(st[1], 3),
                            "agent_speed": round(math.hypot(st[2], st[3]), 2),
                        },
                        evidence,
                    )
                    if j in encounter:
                        encounter[j]["collided"] = True
                in_contact[j] = contact
                if j not in encounter and gap < pcfg.encounter_distance:
                    encounters += 1
                    encounter[j] = {"collided": contact}
                elif (
                    j in encounter
                    and gap > pcfg.encounter_release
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
        if not trial.reached and pics is not None:
            _trial_picture(
                pics / f"trial_{ti + 1}.png",
                spec,
                live_cost[0],
                live_mask,
                trial,
                (est.x, est.y, est.yaw),
                cur.points if cur is not None else None,
            )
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
        tick_ms,
    )


def _record(
    log: list[dict[str, Any]],
    base: tuple[float, int, Any, Pose2, Any, str],
    what: str,
    kind: str,
    extra: dict[str, Any],
    ev: dict[str, Any],
) -> None:
    """Append one collision with its evidence (and its picture when ``ev["pics"]`` is set)."""
    t, ti, robot, est, dec, decision = base
    rec = _collision(t, ti, what, kind, robot, est, dec, decision, ev["plan"])
    rec.update(extra)
    if ev["pics"] is not None:
        ev["pics"].mkdir(parents=True, exist_ok=True)
        name = f"collision_{len(log) + 1}.png"
        collision_picture(
            ev["pics"] / name,
            ev["spec"],
            ev["cost"],
            ev["truth"],
            rec,
            np.asarray(ev["plan"]) if ev["plan"] is not None else None,
            ev["bodies"],
            ev["tracks"],
            ev["r_robot"],
            ev["yield_goal"],
        )
        rec["picture"] = name
    log.append(rec)


@dataclass(frozen=True)
class _Points:
    xy: npt.NDArray[np.float64]
    z: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.xy)


def scan_points(scan: Any, est: Pose2, mount_x: float, max_range: float = 3.0) -> Any:
    """A scan's valid returns (N, 2) in the map frame through the estimated pose."""
    r = scan.ranges.astype(np.float64)
    a = scan.angle_min + np.arange(len(r)) * scan.angle_increment
    ok = np.isfinite(r) & (r > scan.range_min) & (r < max_range)
    local = np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], axis=1)
    return (est @ Pose2(mount_x, 0.0, 0.0)).apply(local)


def _lethal_near(
    cost: npt.NDArray[np.uint8], spec: GridSpec, est: Pose2, reach: float
) -> npt.NDArray[np.float64]:
    """Centres of the costmap's lethal cells (254: obstacles, drawn glass, keep-out) near."""
    win = spec.window((est.x - reach, est.y - reach, est.x + reach, est.y + reach))
    if win.empty:
        return np.zeros((0, 2))
    iy, ix = np.nonzero(cost[win.slices] == 254)
    if len(iy) == 0:
        return np.zeros((0, 2))
    return spec.cell_to_world(np.stack([ix + win.ix0, iy + win.iy0], axis=1))


def _trial_picture(
    path: Any,
    spec: GridSpec,
    cost: npt.NDArray[np.uint8],
    live: npt.NDArray[np.bool_],
    trial: Trial,
    est: tuple[float, float, float],
    plan: Any,
) -> Any:
    """A trial that did not reach its goal: the costmap it ended on, the live obstacles
    (orange), the path driven (green), the last plan (blue), the goal (red)."""
    from augmap.grid.render import MapPicture

    pic = MapPicture.of_costmap(spec, cost)
    pic.tint(live, (255, 140, 0), 0.7, label="live obstacles")
    if trial.path:
        pic.path(np.asarray(trial.path), (0, 170, 0), 2, label="driven")
    if plan is not None and len(plan) > 1:
        pic.path(np.asarray(plan), (0, 110, 255), 2, label="last plan")
    pic.pose(est[0], est[1], est[2], (0, 90, 0), label="robot (SLAM)")
    pic.point(trial.goal, (220, 0, 0), 5, label="goal")
    pic.title(f"trial {trial.index + 1}: not reached ({trial.note[:60]})", 12)
    return pic.save(path)


def _start_yield(
    planner: Any,
    cost: npt.NDArray[np.uint8],
    spec: GridSpec,
    est: Pose2,
    goal: tuple[float, float],
    t: float,
    pcfg: PatrolConfig,
) -> _Yield | None:
    """Plan the way to the place to wait (A* on the costmap: known free space only)."""
    from augmap.nav.astar import NoPathError, smooth_path

    c = cost.copy()
    sc = spec.world_to_cell([[est.x, est.y]])[0]
    if spec.contains(sc)[0]:  # the robot's own cell, whatever the costmap says now
        c[max(0, sc[1] - 1) : sc[1] + 2, max(0, sc[0] - 1) : sc[0] + 2] = np.minimum(
            c[max(0, sc[1] - 1) : sc[1] + 2, max(0, sc[0] - 1) : sc[0] + 2], 252
        )
    try:
        path = planner.plan(c, spec, (est.x, est.y), goal)
        path = smooth_path(path, c, spec)
    except NoPathError:
        return None
    follower = PathFollower(Polyline(path.points), v_max=pcfg.yield_speed, goal_tolerance=0.1)
    return _Yield(goal, t, follower)


def _mover_ahead(
    est: Pose2,
    xy: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
    r_robot: float,
    forward: bool,
) -> bool:
    """A tracked mover within reach in the direction the robot is about to drive."""
    if len(xy) == 0:
        return False
    d = np.hypot(xy[:, 0] - est.x, xy[:, 1] - est.y) - radii - r_robot
    bearing = np.arctan2(xy[:, 1] - est.y, xy[:, 0] - est.x) - est.yaw
    along = np.cos(bearing) * (1.0 if forward else -1.0)
    return bool(np.any((d < 0.35) & (along > 0.3)))


def _body_radius(xy: npt.NDArray[np.float64], cls: str) -> float:
    """A body's radius from the extent of its projected mask points (a camera sees one side:
    the extent is a chord, at most the diameter), at least a person's."""
    if len(xy) < 3:
        return 0.25
    lo = np.percentile(xy, 5, axis=0)
    hi = np.percentile(xy, 95, axis=0)
    r = 0.5 * float(np.hypot(*(hi - lo)))
    floor = 0.22 if cls == "person" else 0.45
    return float(np.clip(r, floor, 2.0))


def _clear_near(mask: npt.NDArray[np.bool_], spec: GridSpec, est: Pose2, radius: float) -> None:
    win = spec.window((est.x - radius, est.y - radius, est.x + radius, est.y + radius))
    if win.empty:
        return
    iy, ix = np.mgrid[win.iy0 : win.iy1, win.ix0 : win.ix1]
    c = spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
    under = (np.hypot(c[:, 0] - est.x, c[:, 1] - est.y) <= radius).reshape(iy.shape)
    mask[win.slices] &= ~under


def _clear_movers(
    mask: npt.NDArray[np.bool_],
    spec: GridSpec,
    xy: npt.NDArray[np.float64],
    radii: npt.NDArray[np.float64],
) -> None:
    for (x, y), r in zip(xy, radii, strict=True):
        win = spec.window((x - r, y - r, x + r, y + r))
        if win.empty:
            continue
        iy, ix = np.mgrid[win.iy0 : win.iy1, win.ix0 : win.ix1]
        c = spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
        inside = (np.hypot(c[:, 0] - x, c[:, 1] - y) <= r).reshape(iy.shape)
        mask[win.slices] &= ~inside


def _collision(
    t: float,
    trial: int,
    what: str,
    kind: str,
    robot: Any,
    est: Pose2,
    dec: Any,
    decision: str,
    plan: Any,
) -> dict[str, Any]:
    """A record of one collision: when, where, what was hit, the plan and the decision."""
    v, w = robot.velocity
    rec: dict[str, Any] = {
        "t": round(t, 2),
        "trial": trial + 1,
        "with": what,
        "kind": kind,
        "x": round(robot.pose.x, 3),
        "y": round(robot.pose.y, 3),
        "yaw": round(robot.pose.yaw, 3),
        "est_x": round(est.x, 3),
        "est_y": round(est.y, 3),
        "est_yaw": round(est.yaw, 3),
        "est_error_m": round(math.hypot(est.x - robot.pose.x, est.y - robot.pose.y), 3),
        "speed": round(v, 3),
        "turn_rate": round(w, 3),
        "decision": decision,
        "reason": dec.reason if dec is not None else "-",
        "plan": [[round(float(x), 2), round(float(y), 2)] for x, y in plan[:40]]
        if plan is not None
        else [],
    }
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
    max_extent: float = 2.6,
) -> tuple[npt.NDArray[np.float64], list[float]]:
    """Centres (N, 2) and radii of compact groups of LiDAR returns the static map does not
    explain.

    Consecutive returns (in angle order) closer than 0.2 m form a group; a group of at least
    ``min_points`` returns spanning at most ``max_extent`` (a person's legs or body, a
    vehicle's side) is a candidate mover. A LiDAR sees only the near side of a body: its radius
    is half the group's span (at least ``0.9 * person_radius``), its centre the returns' mean
    pushed back by 0.6 radius along the ray.
    """
    empty: tuple[npt.NDArray[np.float64], list[float]] = (np.zeros((0, 2)), [])
    r = scan.ranges.astype(np.float64)
    a = scan.angle_min + np.arange(len(r)) * scan.angle_increment
    ok = np.isfinite(r) & (r > scan.range_min) & (r < max_range)
    if ok.sum() < min_points:
        return empty
    sensor = est @ Pose2(mount_x, 0.0, 0.0)
    pts = sensor.apply(np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], axis=1))
    cells = spec.world_to_cell(pts)
    inside = spec.contains(cells)
    free = inside.copy()
    free[inside] = ~lethal[cells[inside, 1], cells[inside, 0]]
    idx = np.nonzero(free)[0]
    if len(idx) < min_points:
        return empty
    p = pts[idx]
    gap = np.hypot(*np.diff(p, axis=0).T) > 0.2
    starts = np.concatenate([[0], np.nonzero(gap)[0] + 1])
    ends = np.concatenate([starts[1:], [len(p)]])
    out = []
    radii = []
    for s0, s1 in zip(starts, ends, strict=True):  # a handful of groups per scan
        if s1 - s0 < min_points:
            continue
        g = p[s0:s1]
        span = float(np.hypot(*(g[-1] - g[0])))
        if span > max_extent:
            continue
        rad = max(0.9 * person_radius, span / 2)
        c = g.mean(axis=0)
        ray = c - np.array([sensor.x, sensor.y])
        c = c + 0.6 * rad * ray / max(float(np.hypot(*ray)), 1e-6)
        out.append(c)
        radii.append(rad)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2), radii


def _obstacle_update(
    layer: Any,
    scan: Any,
    est: Pose2,
    mount_x: float,
    lethal: npt.NDArray[np.bool_],
    movers: npt.NDArray[np.float64],
    mover_radii: npt.NDArray[np.float64] | None = None,
    max_range: float = 4.0,
    margin: float = 0.35,
    footprint: float = 0.3,
) -> npt.NDArray[np.bool_]:
    """Insert a scan into the obstacle layer; return the live obstacle cells.

    Live obstacles are the layer's occupied cells that the static costmap does not already
    block and that are not within a tracked mover's radius + ``margin`` (people and vehicles
    are handled by prediction, not by the obstacle layer). Cells under the robot's footprint
    (``footprint`` metres around it) are cleared, as nav2's obstacle layer does: the robot
    stands there.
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
    if len(movers) and mask.any():
        rad = (
            np.full(len(movers), 0.25)
            if mover_radii is None
            else np.asarray(mover_radii, dtype=np.float64)
        )
        _clear_movers(mask, spec, movers[:, :2], rad + margin)
    return np.asarray(mask)


def truth_mapping(world: World, mcfg: MappingConfig, seed: int = 0) -> MappingResult:
    """A mapping result without the mapping phase: the ground truth as the robot's map.

    The patrol on it tests navigation alone (people, vehicles, changes, recovery) on a perfect
    static map: the robot starts at ``robot.start`` with a fresh SLAM (it localises as it
    patrols), the wearer's edits are applied (keep-out zones, holes), the semantic map is
    empty (no change reports about mapped objects).
    """
    from augmap.edits.ops import parse_edit
    from augmap.semantic.fusion import SemanticFusion
    from augmap.sim.agents import DiffDriveRobot
    from augmap.sim.mapping import make_session
    from augmap.sim.sensors import Labels, SpatialMeshSensor
    from augmap.slam.mapper import Mapper

    spec = world.grid_spec(mcfg.resolution, margin=0.5)
    truth = world.ground_truth(spec, None, mcfg.band)
    robot_map = truth.occupancy.copy()
    session = make_session(world, spec)
    session.set_robot_map(robot_map)
    for i, e in enumerate(sorted(world.edits, key=lambda e: float(e.get("time", 0.0)))):
        e = dict(e)
        e.pop("time", None)
        parsed = parse_edit(e, i, str(world.source or world.name))
        session.apply_edits([parsed], author=parsed.author or "wearer")
    start = world.robot.start
    session.set_robot_pose(start)
    labels = Labels.of_world(world)
    sem_spec = world.grid_spec(mcfg.semantic_resolution, margin=0.5)
    fusion = SemanticFusion(sem_spec, classes=object_classes(world))
    from augmap.sim.mapping import edit_codes

    return MappingResult(
        spec,
        truth,
        robot_map,
        np.full(spec.shape, -1, dtype=np.int8),
        edit_codes(session),
        session.keepout_mask() >= 50,
        session,
        fusion,
        fusion,
        Mapper(mcfg.slam),
        DiffDriveRobot(start, rng=np.random.default_rng(seed + 1)),
        start,
        SpatialMeshSensor(world, mcfg.hmd_mesh, labels=labels, seed=seed + 2),
        None,
        (0.0, 0.0),
        [],
        [],
        [],
        [],
        {"robot_only": None, "collaborative": None},
        {},
        0.0,
        0.0,
        0,
        [],
        labels,
    )
