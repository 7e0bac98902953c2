"""Agents that move in a simulated world: the robot, the headset wearer and the pedestrians.

- :class:`DiffDriveRobot`: a differential-drive base driven by left/right wheel speeds (m/s), so
  a controller's wheel-speed outputs (the fuzzy avoidance's V_L += dV_L, V_R += dV_R) act on it
  directly. The true pose is integrated exactly along arcs; odometry integrates the *measured*
  wheel travel, which has per-wheel scale errors and noise, so it drifts as real odometry does.
- :class:`PathFollower`: pure pursuit from a pose to wheel speeds (turn on the spot first when the
  path points behind), the base controller the fuzzy avoidance corrects.
- :class:`Wearer`: the headset wearer walking a path and looking around (head yaw sweeping around
  the walking direction, pitch looking down at furniture and up), eyes at about 1.6 m.
- :class:`Pedestrians`: the people (:class:`augmap.sim.world.Person`, social force with
  anticipatory collision avoidance) and vehicles (:class:`augmap.sim.world.Vehicle`, drivers who
  brake) moving along their scripted routes during the patrol.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from augmap.geometry import Pose2, wrap_angle
from augmap.sim.sensors import head_pose
from augmap.sim.world import Person, Vehicle, WearerSetup, World
from augmap.typing import FloatArray


def integrate_arc(pose: Pose2, d_left: float, d_right: float, wheel_base: float) -> Pose2:
    """Exact pose after the wheels travelled d_left and d_right metres (constant speeds)."""
    ds = (d_left + d_right) / 2
    dth = (d_right - d_left) / wheel_base
    if abs(dth) < 1e-9:
        dx, dy = ds, 0.0
    else:
        r = ds / dth
        dx, dy = r * math.sin(dth), r * (1 - math.cos(dth))
    return pose @ Pose2(dx, dy, dth)


def wheel_speeds(v: float, w: float, wheel_base: float) -> tuple[float, float]:
    """(v_left, v_right) in m/s for a forward speed v (m/s) and turn rate w (rad/s)."""
    return v - w * wheel_base / 2, v + w * wheel_base / 2


@dataclass(frozen=True)
class DiffDriveParams:
    """Geometry, limits and odometry errors of a differential-drive robot.

    Attributes:
        wheel_base: distance between the wheels (m).
        max_wheel_speed: |v| limit per wheel (m/s).
        max_wheel_accel: |dv/dt| limit per wheel (m/s^2).
        odom_scale: systematic (left, right) scale errors of the measured wheel travel.
        odom_noise: noise of measured wheel travel, standard deviation per metre travelled.
        wheel_base_odom: the wheel base the odometry believes (a calibration error).
    """

    wheel_base: float = 0.35
    max_wheel_speed: float = 0.7
    max_wheel_accel: float = 1.5
    odom_scale: tuple[float, float] = (1.008, 0.995)
    odom_noise: float = 0.01
    wheel_base_odom: float = 0.352


class DiffDriveRobot:
    """A differential-drive robot: wheel speeds in, true pose and drifting odometry out."""

    def __init__(
        self,
        start: Pose2,
        params: DiffDriveParams | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.params = params or DiffDriveParams()
        self.pose = start
        self.odom = Pose2()
        self.v_left = 0.0
        self.v_right = 0.0
        self.distance = 0.0
        self._rng = rng

    @property
    def velocity(self) -> tuple[float, float]:
        """(v, w): forward speed (m/s) and turn rate (rad/s)."""
        v = (self.v_left + self.v_right) / 2
        return v, (self.v_right - self.v_left) / self.params.wheel_base

    def step(self, v_left: float, v_right: float, dt: float) -> None:
        """Drive the wheels towards the commanded speeds for dt seconds (limits applied)."""
        p = self.params
        lim = p.max_wheel_accel * dt

        def clamp(cmd: float, cur: float) -> float:
            cmd = max(-p.max_wheel_speed, min(p.max_wheel_speed, cmd))
            return cur + max(-lim, min(lim, cmd - cur))

        self.v_left = clamp(v_left, self.v_left)
        self.v_right = clamp(v_right, self.v_right)
        dl, dr = self.v_left * dt, self.v_right * dt
        self.pose = integrate_arc(self.pose, dl, dr, p.wheel_base)
        self.distance += abs(dl + dr) / 2
        ml, mr = dl * p.odom_scale[0], dr * p.odom_scale[1]
        if self._rng is not None:
            ml += self._rng.normal(0.0, p.odom_noise * math.sqrt(abs(dl)) + 1e-12)
            mr += self._rng.normal(0.0, p.odom_noise * math.sqrt(abs(dr)) + 1e-12)
        self.odom = integrate_arc(self.odom, ml, mr, p.wheel_base_odom)

    def stop(self) -> None:
        """Stop both wheels."""
        self.v_left = self.v_right = 0.0


class Polyline:
    """A path of way points parametrised by arc length."""

    def __init__(self, points: Sequence[Sequence[float]] | FloatArray) -> None:
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        seg = np.diff(self.points, axis=0)
        self._lens = np.hypot(seg[:, 0], seg[:, 1]) if len(seg) else np.zeros(0)
        self._cum = np.concatenate([[0.0], np.cumsum(self._lens)])

    @property
    def length(self) -> float:
        """Length of the polyline (m)."""
        return float(self._cum[-1])

    def at(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) at arc length s (clamped to the ends)."""
        if len(self.points) == 1:
            return float(self.points[0, 0]), float(self.points[0, 1]), 0.0
        s = min(max(s, 0.0), self.length)
        i = min(int(np.searchsorted(self._cum, s, side="right")) - 1, len(self._lens) - 1)
        u = (s - self._cum[i]) / self._lens[i] if self._lens[i] > 0 else 0.0
        a, b = self.points[i], self.points[i + 1]
        p = a + u * (b - a)
        return float(p[0]), float(p[1]), math.atan2(b[1] - a[1], b[0] - a[0])

    def project(self, xy: Sequence[float], s_min: float = 0.0) -> float:
        """Arc length of the closest point at or after s_min."""
        best, best_d = s_min, math.inf
        p = np.asarray(xy, dtype=np.float64)
        for i in range(len(self._lens)):
            if self._cum[i + 1] < s_min or self._lens[i] == 0:
                continue
            a, b = self.points[i], self.points[i + 1]
            u = float(np.clip(np.dot(p - a, b - a) / self._lens[i] ** 2, 0.0, 1.0))
            s = max(self._cum[i] + u * self._lens[i], s_min)
            q = self.at(s)
            d = math.hypot(q[0] - p[0], q[1] - p[1])
            if d < best_d:
                best, best_d = s, d
        return best


@dataclass
class PathFollower:
    """Pure pursuit along a path of points (map frame) to wheel speeds.

    Attributes:
        path: the path to follow.
        v_max: cruise speed (m/s).
        w_max: turn-rate limit (rad/s).
        lookahead: pursuit distance (m).
        goal_tolerance: distance at which the goal counts as reached (m).
        wheel_base: the robot's wheel base (m).
    """

    path: Polyline
    v_max: float = 0.5
    w_max: float = 1.5
    lookahead: float = 0.35
    goal_tolerance: float = 0.12
    wheel_base: float = 0.35
    progress: float = 0.0

    def done(self, pose: Pose2) -> bool:
        """Whether ``pose`` is within the goal tolerance of the path's end."""
        gx, gy = self.path.points[-1]
        return math.hypot(gx - pose.x, gy - pose.y) <= self.goal_tolerance

    def command(self, pose: Pose2, speed_scale: float = 1.0) -> tuple[float, float]:
        """Wheel speeds (v_left, v_right) that steer the pose along the path."""
        if self.done(pose):
            return 0.0, 0.0
        self.progress = self.path.project((pose.x, pose.y), self.progress)
        tx, ty, _ = self.path.at(self.progress + self.lookahead)
        dx, dy = tx - pose.x, ty - pose.y
        dist = math.hypot(dx, dy)
        err = wrap_angle(math.atan2(dy, dx) - pose.yaw)
        if abs(err) > math.radians(50):  # turn on the spot first
            w = math.copysign(min(self.w_max, 2.5 * abs(err)), err)
            return wheel_speeds(0.0, w, self.wheel_base)
        remaining = self.path.length - self.progress
        v = min(self.v_max * speed_scale, 0.8 * max(remaining, dist) + 0.05)
        curvature = 2 * math.sin(err) / max(dist, 1e-3)
        w = max(-self.w_max, min(self.w_max, v * curvature))
        v *= max(0.2, math.cos(err))
        return wheel_speeds(v, w, self.wheel_base)


class Wearer:
    """The headset wearer: walks a path and looks around while walking.

    The head's yaw sweeps +-``look_amplitude`` around the walking direction with period
    ``look_period``; the pitch alternates between looking down (at furniture) and ahead.
    """

    def __init__(
        self,
        setup: WearerSetup,
        eye_height: float = 1.6,
        look_amplitude_deg: float = 70.0,
        look_period: float = 5.0,
        pitch_down_deg: float = 35.0,
        pitch_up_deg: float = -5.0,
    ) -> None:
        self.setup = setup
        self.path = Polyline(setup.path) if setup.path else Polyline([[0.0, 0.0]])
        self.eye_height = eye_height
        self.look_amplitude = math.radians(look_amplitude_deg)
        self.look_period = look_period
        self.pitch_down = math.radians(pitch_down_deg)
        self.pitch_up = math.radians(pitch_up_deg)

    @property
    def active(self) -> bool:
        """Whether the wearer has a path to walk."""
        return bool(self.setup.path)

    def finished(self, t: float) -> bool:
        """Whether the wearer has reached the end of the path at time ``t`` (s)."""
        return (t - self.setup.start) * self.setup.speed >= self.path.length

    def state(self, t: float) -> tuple[float, float, float, float]:
        """(x, y, head yaw, head pitch) at time t (s after mapping starts)."""
        s = max(0.0, t - self.setup.start) * self.setup.speed
        x, y, heading = self.path.at(s)
        ph = 2 * math.pi * t / self.look_period
        yaw = wrap_angle(heading + self.look_amplitude * math.sin(ph))
        mid = (self.pitch_down + self.pitch_up) / 2
        amp = (self.pitch_down - self.pitch_up) / 2
        pitch = mid + amp * math.sin(ph * 0.5 + 0.7)
        return x, y, yaw, pitch

    def head_pose(self, t: float) -> FloatArray:
        """4x4 head pose in the map at time t."""
        x, y, yaw, pitch = self.state(t)
        return head_pose(x, y, yaw, pitch, self.eye_height)


class ClearanceField:
    """Distance (m) from any point of the room to the nearest static obstacle, and its gradient.

    Obstacles are what the ground truth marks occupied in the height band (walls, furniture,
    glass, holes in the floor) and everything outside the room; the field is an exact
    Euclidean distance transform at ``resolution``.
    """

    def __init__(
        self,
        world: World,
        t: float | None = 0.0,
        band: tuple[float, float] = (0.05, 1.3),
        resolution: float = 0.02,
    ) -> None:
        from scipy import ndimage

        from augmap.grid.spec import GridSpec

        self.spec = GridSpec.covering(world.bounds(0.3), resolution)
        gt = world.ground_truth(self.spec, t, band)
        blocked = (gt.occupancy == 100) | ~(gt.region | (gt.occupancy >= 0))
        self.blocked = blocked
        dist = ndimage.distance_transform_edt(~blocked)
        self.dist = np.asarray(dist, dtype=np.float64) * resolution
        gy, gx = np.gradient(self.dist, resolution)
        self.grad = np.stack([gx, gy], axis=-1)

    def _cell(self, x: float, y: float) -> tuple[int, int] | None:
        c = self.spec.world_to_cell([[x, y]])[0]
        if not self.spec.contains(c)[0]:
            return None
        return int(c[0]), int(c[1])

    def at(self, x: float, y: float) -> float:
        """Distance to the nearest obstacle (0 inside one or outside the grid)."""
        c = self._cell(x, y)
        return 0.0 if c is None else float(self.dist[c[1], c[0]])

    def normal(self, x: float, y: float) -> tuple[float, float]:
        """Unit direction away from the nearest obstacle ((0, 0) where undefined)."""
        c = self._cell(x, y)
        if c is None:
            return 0.0, 0.0
        g = self.grad[c[1], c[0]]
        n = math.hypot(g[0], g[1])
        return (float(g[0] / n), float(g[1] / n)) if n > 1e-9 else (0.0, 0.0)


@dataclass(frozen=True)
class CrowdConfig:
    """Parameters of the people and vehicles model (SI units).

    People follow the social-force model (Helbing & Molnar 1995) with the anticipatory
    time-to-collision interaction of Karamouzas, Skinner & Guy (2014, "Universal power law
    governing pedestrian interactions"): an interaction energy ``k / tau^2 exp(-tau / tau0)``
    in the time to collision tau, whose gradient in velocity steers a walker around a body
    (moving or standing) seconds before reaching it; walls and furniture push with an
    exponential force ``wall_a exp((r - d) / wall_b)``. Bodies never interpenetrate by a
    walker's own motion: a step that would overlap the robot, another person, a vehicle or an
    obstacle slides along it instead. A walker who makes no progress for ``patience`` seconds
    turns back along the path (nobody waits forever).

    Vehicles follow their paths (turning at most ``vehicle_turn_rate``), brake at
    ``vehicle_brake`` for anything in their swept lane within the stopping distance plus
    ``vehicle_gap``, and do not swerve; after ``vehicle_patience`` seconds blocked they back
    away along the path they came.

    Attributes:
        relax: relaxation time of the driving force (s).
        ttc_k, ttc_tau0: strength (m^2/s^2) and horizon (s) of the anticipatory interaction.
        ttc_range: bodies farther than this are ignored (m).
        max_accel: cap on a walker's total acceleration (m/s^2).
        max_speed_factor: a walker is never faster than this times its preferred speed.
        wall_a, wall_b: wall force magnitude (m/s^2) and range (m).
        waypoint_radius: a way point counts as reached within this distance (m).
        patience: seconds without progress before a walker turns back.
        vehicle_brake: deceleration of vehicles (m/s^2).
        vehicle_gap: distance a vehicle keeps to what stands in its lane (m).
        vehicle_turn_rate: steering limit of vehicles (rad/s).
        vehicle_patience: seconds a blocked vehicle waits before backing off.
    """

    relax: float = 0.5
    ttc_k: float = 1.5
    ttc_tau0: float = 3.0
    ttc_range: float = 5.0
    max_accel: float = 4.0
    max_speed_factor: float = 1.3
    wall_a: float = 3.0
    wall_b: float = 0.12
    waypoint_radius: float = 0.4
    patience: float = 8.0
    vehicle_brake: float = 2.0
    vehicle_gap: float = 0.8
    vehicle_turn_rate: float = 1.0
    vehicle_patience: float = 12.0


def ttc_force(
    w: FloatArray, v: FloatArray, r: float, k: float, tau0: float
) -> tuple[FloatArray, float]:
    """Anticipatory force on a body at relative position ``w`` (self - other) with relative
    velocity ``v`` (self - other) and combined radius ``r``: ``-grad_v E(tau)`` with
    ``E = k / tau^2 exp(-tau / tau0)`` (Karamouzas et al. 2014); returns (force (2,), tau).

    Zero when no collision is predicted (tau = inf); overlapping bodies give tau = 0 and a
    push straight apart.
    """
    c = float(w @ w) - r * r
    if c < 0:
        n = float(np.hypot(*w))
        return (w / n if n > 1e-9 else np.zeros(2)) * k, 0.0
    a = float(v @ v)
    b = float(w @ v)
    if a < 1e-9 or b >= 0:
        return np.zeros(2), math.inf
    disc = b * b - a * c
    if disc <= 0:
        return np.zeros(2), math.inf
    sq = math.sqrt(disc)
    tau = (-b - sq) / a
    if tau <= 0:
        return np.zeros(2), math.inf
    mag = k * math.exp(-tau / tau0) * (2.0 / tau + 1.0 / tau0) / (tau * sq)
    return mag * (w + v * tau), tau


class _Walker:
    """The state of one person or vehicle along its route."""

    def __init__(self, agent: Person) -> None:
        self.agent = agent
        self.route = np.asarray(agent.path, dtype=np.float64)
        self.pos = self.route[0].copy()
        self.vel = np.zeros(2)
        d = self.route[1] - self.route[0]
        self.heading = math.atan2(d[1], d[0])
        self.target = 1
        self.step_dir = 1
        self.active = False
        self.gone = False
        self.best = math.inf  # nearest approach to the current way point
        self.stalled = 0.0

    @property
    def goal(self) -> FloatArray:
        return self.route[self.target]  # type: ignore[no-any-return]

    def advance(self) -> None:
        """Head for the next way point of the route (turning at the ends of a pingpong route)."""
        n = len(self.route)
        mode = self.agent.mode
        nxt = self.target + self.step_dir
        if mode == "cycle":
            nxt %= n
        elif not 0 <= nxt < n:
            if mode == "once":
                self.gone = True
                return
            self.step_dir = -self.step_dir
            nxt = self.target + self.step_dir
        self.target = nxt
        self.best = math.inf
        self.stalled = 0.0

    def turn_back(self) -> None:
        """Give up on the current way point and walk back the way they came."""
        n = len(self.route)
        self.step_dir = -self.step_dir
        nxt = self.target + self.step_dir
        if self.agent.mode == "cycle":
            nxt %= n
        else:
            nxt = min(max(nxt, 0), n - 1)
        self.target = nxt
        self.best = math.inf
        self.stalled = 0.0

    def discs(self) -> FloatArray:
        return self.agent.discs(float(self.pos[0]), float(self.pos[1]), self.heading)


class Pedestrians:
    """People and vehicles moving through the world as people and drivers do.

    People walk their scripted routes (way point to way point) under the social-force model
    with anticipatory collision avoidance (:class:`CrowdConfig`): they steer around the robot,
    standing or driving, around each other and around vehicles, keep off walls and furniture,
    never walk through anything, and turn back when blocked for ``patience`` seconds. Vehicles
    drive their routes and brake for what is in their lane. With ``give_way=False`` people and
    vehicles ignore the robot (they still avoid each other): avoiding them is then the robot's
    job alone.

    Times are seconds after the patrol starts; ``agents`` are :class:`~augmap.sim.world.Person`
    and :class:`~augmap.sim.world.Vehicle` (``world.agents``).
    """

    def __init__(
        self,
        agents: Sequence[Person],
        give_way: bool = True,
        field: ClearanceField | None = None,
        config: CrowdConfig | None = None,
    ) -> None:
        self.people = tuple(agents)
        self.give_way = give_way
        self.field = field
        self.config = config or CrowdConfig()
        self.walkers = [_Walker(a) for a in self.people]
        self.t = 0.0

    def states(self) -> list[tuple[float, float, float, float] | None]:
        """(x, y, vx, vy) of every agent now (None when not in the room)."""
        return [
            (float(w.pos[0]), float(w.pos[1]), float(w.vel[0]), float(w.vel[1]))
            if w.active and not w.gone
            else None
            for w in self.walkers
        ]

    def headings(self) -> list[float]:
        """Heading (rad) of every agent's body now."""
        return [w.heading for w in self.walkers]

    def bodies(self) -> list[tuple[FloatArray, float] | None]:
        """Disc centres (K, 2) and disc radius of every agent now (None when absent)."""
        return [
            (w.discs(), w.agent.radius) if w.active and not w.gone else None for w in self.walkers
        ]

    def step(
        self,
        dt: float,
        robot_xy: tuple[float, float],
        robot_radius: float,
        robot_velocity: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        """Advance dt seconds with the robot (a disc) at ``robot_xy`` moving at
        ``robot_velocity`` (map frame, m/s)."""
        self.t += dt
        robot = np.asarray(robot_xy, dtype=np.float64)
        for w in self.walkers:
            if not w.active and not w.gone and self.t >= w.agent.start:
                # someone enters where there is room: not onto the robot or another body
                w.active = self._room_to_enter(w, robot, robot_radius)
        live = [w for w in self.walkers if w.active and not w.gone]
        rvel = np.asarray(robot_velocity, dtype=np.float64)
        # everyone decides on the positions at the start of the tick, then all move
        bodies = {id(w): w.discs() for w in live}
        moves = []
        for w in live:
            if isinstance(w.agent, Vehicle):
                moves.append(self._drive(w, live, bodies, robot, rvel, robot_radius, dt))
            else:
                moves.append(self._walk(w, live, bodies, robot, rvel, robot_radius, dt))
        for w, (pos, vel, heading) in zip(live, moves, strict=True):
            w.pos, w.vel, w.heading = pos, vel, heading
            self._progress(w, dt)

    def _room_to_enter(self, w: _Walker, robot: FloatArray, robot_radius: float) -> bool:
        """Whether the agent's first body fits at its start point (clear of the robot and of
        everyone already in the room, by a step's margin)."""
        margin = 0.1
        mine = w.discs()
        r = w.agent.radius
        gap = np.hypot(mine[:, 0] - robot[0], mine[:, 1] - robot[1]).min()
        if gap < r + robot_radius + margin:
            return False
        for o in self.walkers:
            if o is w or not o.active or o.gone:
                continue
            theirs = o.discs()
            d = np.hypot(
                mine[:, None, 0] - theirs[None, :, 0], mine[:, None, 1] - theirs[None, :, 1]
            )
            if float(d.min()) < r + o.agent.radius + margin:
                return False
        return True

    # -- people -----------------------------------------------------------------------------
    def _walk(
        self,
        w: _Walker,
        live: list[_Walker],
        bodies: dict[int, FloatArray],
        robot: FloatArray,
        rvel: FloatArray,
        r_robot: float,
        dt: float,
    ) -> tuple[FloatArray, FloatArray, float]:
        cfg = self.config
        a = w.agent
        to_goal = w.goal - w.pos
        dist = float(np.hypot(*to_goal))
        e = to_goal / dist if dist > 1e-9 else np.zeros(2)
        force = (a.speed * e - w.vel) / cfg.relax
        others: list[tuple[FloatArray, FloatArray, float]] = []  # (centre, velocity, radius)
        for o in live:
            if o is w:
                continue
            for c in bodies[id(o)]:
                others.append((c, o.vel, o.agent.radius))
        if self.give_way:
            others.append((robot, rvel, r_robot))
        avoid = np.zeros(2)
        for c, v, r in others:
            rel = w.pos - c
            if float(rel @ rel) > cfg.ttc_range**2:
                continue
            f, _ = ttc_force(rel, w.vel - v, a.radius + r, cfg.ttc_k, cfg.ttc_tau0)
            n = float(np.hypot(*f))
            if n > 0:
                # nearly head-on: keep to the right, as walkers do, instead of braking only
                side = np.array([e[1], -e[0]])
                if abs(float(f @ side)) < 0.25 * n and float(f @ e) < 0:
                    f = f + 0.5 * n * side
            avoid += f
        force = force + avoid
        if self.field is not None:
            d = self.field.at(*w.pos)
            if d < a.radius + 4 * cfg.wall_b:
                nx, ny = self.field.normal(*w.pos)
                force = force + cfg.wall_a * math.exp((a.radius - d) / cfg.wall_b) * np.array(
                    [nx, ny]
                )
        mag = float(np.hypot(*force))
        if mag > cfg.max_accel:
            force = force * (cfg.max_accel / mag)
        vel = w.vel + force * dt
        vmax = cfg.max_speed_factor * a.speed
        sp = float(np.hypot(*vel))
        if sp > vmax:
            vel = vel * (vmax / sp)
        obstacles = [(c, r) for c, _, r in others]
        step = self._constrain(w.pos, vel * dt, a.radius, obstacles)
        vel = step / dt
        heading = math.atan2(vel[1], vel[0]) if float(np.hypot(*vel)) > 0.05 else w.heading
        return w.pos + step, vel, heading

    def _constrain(
        self,
        pos: FloatArray,
        step: FloatArray,
        radius: float,
        obstacles: list[tuple[FloatArray, float]],
    ) -> FloatArray:
        """The part of a step that does not push the body into another one or an obstacle:
        the approaching component is removed (the body slides along), twice at most."""
        for _ in range(2):
            new = pos + step
            fixed = True
            for c, r in obstacles:
                rel = new - c
                d = float(np.hypot(*rel))
                if d < radius + r:
                    n0 = pos - c
                    d0 = float(np.hypot(*n0))
                    if d0 < 1e-9 or d >= d0:
                        continue  # already overlapping (the other one moved in): may leave
                    nrm = n0 / d0
                    along = float(step @ nrm)
                    if along < 0:
                        step = step - along * nrm
                        fixed = False
            if self.field is not None:
                dn = self.field.at(*new)
                d0 = self.field.at(*pos)
                if dn < radius and dn < d0:
                    nx, ny = self.field.normal(*pos)
                    nrm = np.array([nx, ny])
                    along = float(step @ nrm)
                    if along < 0:
                        step = step - along * nrm
                        fixed = False
            if fixed:
                return step
        new = pos + step
        for c, r in obstacles:
            d, d0 = float(np.hypot(*(new - c))), float(np.hypot(*(pos - c)))
            if d < radius + r and d < d0:
                return np.zeros(2)
        if self.field is not None:
            dn = self.field.at(*new)
            if dn < radius and dn < self.field.at(*pos):
                return np.zeros(2)
        return step

    # -- vehicles ---------------------------------------------------------------------------
    def _drive(
        self,
        w: _Walker,
        live: list[_Walker],
        bodies: dict[int, FloatArray],
        robot: FloatArray,
        rvel: FloatArray,
        r_robot: float,
        dt: float,
    ) -> tuple[FloatArray, FloatArray, float]:
        cfg = self.config
        a = w.agent
        assert isinstance(a, Vehicle)
        to_goal = w.goal - w.pos
        want = math.atan2(to_goal[1], to_goal[0])
        err = wrap_angle(want - w.heading)
        turn = max(-cfg.vehicle_turn_rate * dt, min(cfg.vehicle_turn_rate * dt, err))
        speed = float(np.hypot(*w.vel))
        # a long body turning sweeps a circle around its centre: not while someone is in it
        others_near = [(robot, r_robot)] if self.give_way else []
        for o in live:
            if o is not w:
                others_near.extend((c, o.agent.radius) for c in bodies[id(o)])
        sweep = a.reach + 0.3
        if abs(turn) > 1e-9 and speed < 0.3:
            for c, r in others_near:
                if float(np.hypot(*(c - w.pos))) < sweep + r:
                    turn = 0.0
                    break
        heading = wrap_angle(w.heading + turn)
        target = a.speed * max(0.0, math.cos(err)) if abs(err) < math.radians(60) else 0.0
        # what stands in the lane ahead (the robot, people, other vehicles)
        fwd = np.array([math.cos(heading), math.sin(heading)])
        lat = np.array([-fwd[1], fwd[0]])
        stop = speed * speed / (2 * cfg.vehicle_brake) + cfg.vehicle_gap + a.size[0] / 2
        look = stop + speed * dt
        centres: list[tuple[FloatArray, float]] = []
        if self.give_way:
            centres.append((robot, r_robot))
        for o in live:
            if o is not w:
                centres.extend((c, o.agent.radius) for c in bodies[id(o)])
        free = math.inf
        for c, r in centres:
            rel = c - w.pos
            ahead = float(rel @ fwd)
            side = abs(float(rel @ lat))
            if ahead > 0 and side < a.size[1] / 2 + r + 0.2 and ahead < look + r:
                free = min(free, ahead - r - a.size[0] / 2)
        if free < math.inf:
            room = max(0.0, free - cfg.vehicle_gap)
            target = min(target, math.sqrt(2 * cfg.vehicle_brake * room))
        if target > speed:
            speed = min(target, speed + 1.0 * dt)
        else:
            speed = max(target, speed - cfg.vehicle_brake * dt)
        vel = speed * fwd
        return w.pos + vel * dt, vel, heading

    def _progress(self, w: _Walker, dt: float) -> None:
        cfg = self.config
        d = float(np.hypot(*(w.goal - w.pos)))
        reach = cfg.waypoint_radius + (w.agent.size[0] / 4 if isinstance(w.agent, Vehicle) else 0.0)
        if d <= reach:
            w.advance()
            return
        if d < w.best - 0.05:
            w.best = d
            w.stalled = 0.0
        else:
            w.stalled += dt
        patience = cfg.vehicle_patience if isinstance(w.agent, Vehicle) else cfg.patience
        if w.stalled >= patience:
            w.turn_back()
