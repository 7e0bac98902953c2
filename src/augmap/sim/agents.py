"""Agents that move in a simulated world: the robot, the headset wearer and the pedestrians.

- :class:`DiffDriveRobot`: a differential-drive base driven by left/right wheel speeds (m/s), so
  a controller's wheel-speed outputs (the fuzzy avoidance's V_L += dV_L, V_R += dV_R) act on it
  directly. The true pose is integrated exactly along arcs; odometry integrates the *measured*
  wheel travel, which has per-wheel scale errors and noise, so it drifts as real odometry does.
- :class:`PathFollower`: pure pursuit from a pose to wheel speeds (turn on the spot first when the
  path points behind), the base controller the fuzzy avoidance corrects.
- :class:`Wearer`: the headset wearer walking a path and looking around (head yaw sweeping around
  the walking direction, pitch looking down at furniture and up), eyes at about 1.6 m.
- Pedestrians are :class:`augmap.sim.world.Person` (scripted paths at ~1.2 m/s).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from augmap.geometry import Pose2, wrap_angle
from augmap.sim.sensors import head_pose
from augmap.sim.world import Person, WearerSetup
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


class Pedestrians:
    """People walking their scripted paths who give way to the robot, as people do.

    A person stops while the robot stands in their way (its footprint within ``clearance`` of
    theirs, less than ``cone_deg`` off their walking direction) and walks on when it is clear or
    after ``max_wait`` seconds. They do not dodge a robot that comes from the side or behind:
    not driving into people stays the robot's job. With ``give_way=False`` people never stop.
    """

    def __init__(
        self,
        people: Sequence[Person],
        give_way: bool = True,
        clearance: float = 0.35,
        cone_deg: float = 50.0,
        max_wait: float = 10.0,
    ) -> None:
        self.people = tuple(people)
        self.give_way = give_way
        self.clearance = clearance
        self.cone = math.radians(cone_deg)
        self.max_wait = max_wait
        self.walked = [0.0] * len(self.people)
        self.waited = [0.0] * len(self.people)
        self.t = 0.0

    def states(self) -> list[tuple[float, float, float, float] | None]:
        """(x, y, vx, vy) of every person now (None when not in the room)."""
        out: list[tuple[float, float, float, float] | None] = []
        for p, s in zip(self.people, self.walked, strict=True):
            out.append(None if self.t < p.start else p.state_at(s))
        return out

    def step(self, dt: float, robot_xy: tuple[float, float], robot_radius: float) -> None:
        """Advance dt seconds; people in the robot's way wait."""
        self.t += dt
        for i, p in enumerate(self.people):
            if self.t < p.start:
                continue
            st = p.state_at(self.walked[i])
            blocked = False
            if st is not None and self.give_way:
                dx, dy = robot_xy[0] - st[0], robot_xy[1] - st[1]
                d = math.hypot(dx, dy)
                heading = math.atan2(st[3], st[2])
                ahead = abs(wrap_angle(math.atan2(dy, dx) - heading)) <= self.cone
                blocked = ahead and d <= p.radius + robot_radius + self.clearance
            if blocked and self.waited[i] < self.max_wait:
                self.waited[i] += dt
                continue
            if not blocked:
                self.waited[i] = 0.0
            self.walked[i] += p.speed * dt
