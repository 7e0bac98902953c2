"""A collision monitor: the last check between the controller and the wheels.

Like nav2's ``collision_monitor`` (its "approach" mode), it works on raw sensor points, not on
maps or tracks: whatever the planner, the tracker or the obstacle layers missed (a person
right beside a door jamb whose LiDAR returns fall on the wall's inflation, a body below the
camera's view), if a sensor sees it, the robot does not drive into it. The commanded motion
(forward speed v, turn rate w) is simulated ``horizon_s`` ahead; the first predicted footprint
(a disc of the robot's radius + ``margin``) that meets a point gives the time to collision t:

- t <= ``stop_time``: no translation (turning on the spot moves no part of a round footprint);
- t <= ``slow_time``: the translation is scaled by ``(t - stop_time) / (slow_time - stop_time)``;
- a point already inside the footprint allows only motions that move away from it.

The points are the LiDAR returns, the depth camera's points between the floor and the robot's
top, and the costmap's lethal cells (what the map knows but no sensor sees: glass drawn by a
person, a hole kept out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import Pose2

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MonitorConfig:
    """Times in seconds, distances in metres.

    Attributes:
        horizon_s, step_s: how far ahead and how finely the commanded motion is simulated.
        margin: added to the robot's radius.
        stop_time: a collision predicted this soon stops the translation.
        slow_time: ... this soon slows it.
        reach: points farther than this from the robot are ignored.
    """

    horizon_s: float = 1.2
    step_s: float = 0.1
    margin: float = 0.03
    stop_time: float = 0.5
    slow_time: float = 1.2
    reach: float = 2.0

    def __post_init__(self) -> None:
        if not (0 < self.step_s <= self.horizon_s and 0 <= self.stop_time <= self.slow_time):
            raise InputError(
                "MonitorConfig needs 0 < step_s <= horizon_s and 0 <= stop_time <= slow_time"
            )
        if self.margin < 0 or self.reach <= 0:
            raise InputError("MonitorConfig: margin >= 0 and reach > 0")


@dataclass(frozen=True)
class MonitorResult:
    """The monitor's verdict: translation scale in [0, 1], the predicted time to collision
    (inf: none within the horizon) and the nearest point's distance to the footprint's edge."""

    scale: float
    time_to_collision: float
    clearance: float


class CollisionMonitor:
    """Checks commands against sensor points (see the module docstring)."""

    def __init__(self, radius: float, config: MonitorConfig | None = None) -> None:
        if radius <= 0:
            raise InputError(f"robot radius must be > 0, got {radius!r}")
        self.radius = float(radius)
        self.config = config or MonitorConfig()

    def check(self, pose: Pose2, v: float, w: float, points: npt.ArrayLike) -> MonitorResult:
        """The verdict for moving at (v, w) from ``pose`` among ``points`` (N, 2), map frame."""
        cfg = self.config
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(p):
            near = np.hypot(p[:, 0] - pose.x, p[:, 1] - pose.y) <= cfg.reach
            p = p[near]
        if len(p) == 0:
            return MonitorResult(1.0, math.inf, math.inf)
        r = self.radius + cfg.margin
        d0 = np.hypot(p[:, 0] - pose.x, p[:, 1] - pose.y)
        clearance = float(d0.min()) - self.radius
        n = max(1, round(cfg.horizon_s / cfg.step_s))
        t = np.arange(1, n + 1) * cfg.step_s
        # the unicycle's arc from the pose
        if abs(w) < 1e-6:
            dx, dy = v * t, np.zeros_like(t)
        else:
            dx = v / w * np.sin(w * t)
            dy = v / w * (1.0 - np.cos(w * t))
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        cx = pose.x + c * dx - s * dy
        cy = pose.y + s * dx + c * dy
        d = np.hypot(p[None, :, 0] - cx[:, None], p[None, :, 1] - cy[:, None])
        if float(d0.min()) < r:
            # already touching the margin: only motion that does not close in is allowed
            inside = d0 < r
            closer = (d[0][inside] < d0[inside] - 1e-9).any()
            return MonitorResult(0.0 if closer else 1.0, 0.0 if closer else math.inf, clearance)
        hit = (d < r).any(axis=1)
        if not hit.any():
            return MonitorResult(1.0, math.inf, clearance)
        ttc = float(t[int(np.argmax(hit))])
        if ttc <= cfg.stop_time:
            scale = 0.0
        elif ttc <= cfg.slow_time and cfg.slow_time > cfg.stop_time:
            scale = (ttc - cfg.stop_time) / (cfg.slow_time - cfg.stop_time)
        else:
            scale = 1.0
        return MonitorResult(scale, ttc, clearance)

    def limit(
        self,
        pose: Pose2,
        v_left: float,
        v_right: float,
        wheel_base: float,
        points: npt.ArrayLike,
    ) -> tuple[float, float, MonitorResult]:
        """Wheel speeds with the translation limited; the turn rate is kept."""
        v = (v_left + v_right) / 2
        w = (v_right - v_left) / wheel_base
        res = self.check(pose, v, w, points)
        if res.scale >= 1.0:
            return v_left, v_right, res
        v2 = v * res.scale
        return v2 - w * wheel_base / 2, v2 + w * wheel_base / 2, res
