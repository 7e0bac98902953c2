"""People as moving obstacles: image motion -> metric velocity, and constant-velocity Kalman tracks.

Image motion (the paper's eqs. 15-20). A person's detection centre in the current frame A and
the previous frame B gives the pixel displacement ``dx = x_A - x_B``, ``dy = y_A - y_B``; with the
depth D (m) and the focal lengths fx, fy (px) the metric displacement is ``x_S = dx / fx * D``,
``y_S = dy / fy * D``, its length ``d_S = sqrt(x_S^2 + y_S^2)`` and the speed ``v_S = d_S / dt``
(:func:`image_motion`). Because that displacement lies in the image plane (camera x right, y
down), :func:`image_motion_to_map` adds the depth change along the optical axis and rotates the
result into the map frame; :func:`detections_to_map` places detections on the map by the exact
pinhole model, so the tracker works in map-frame metres.

Tracking (eqs. 21-22). Each track is a constant-velocity Kalman filter on ``[x, y, vx, vy]``
(map frame, m and m/s) with ``F = [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]]``
and continuous white-noise-acceleration process noise (``accel_noise``, m/s^1.5). Measurements
are positions, optionally with the image-derived velocity. Association is global nearest
neighbour (Hungarian on squared Mahalanobis distances) inside a chi-square gate; an unmatched
detection starts a tentative track, confirmed after ``confirm_hits`` hits; a track dies after
``max_misses`` missed frames (a tentative one after its first miss) or ``max_age_s`` without an
update.
:meth:`Track.predict` gives the position a horizon ahead (default 1 s) with its covariance.

Example::

    tracker = PeopleTracker()
    for t, xy in frames:                       # xy: (N, 2) map-frame detections at time t
        tracker.update(t, xy)
    for tr in tracker.confirmed():
        mean, cov = tr.predict(1.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.typing import FloatArray

CHI2_2DOF_999 = 13.8155  # 99.9% gate for a 2D position innovation


# ---------------------------------------------------------------------------------------------
# image motion (eqs. 15-20)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImageMotion:
    """Per-detection motion between two frames (arrays of shape (N,)).

    Attributes:
        dx_px, dy_px: pixel displacement x_A - x_B, y_A - y_B (current minus previous).
        x_s, y_s: metric displacement in the image plane (m): d / f * D.
        d_s: its length (m).
        v_s: speed d_s / dt (m/s).
    """

    dx_px: FloatArray
    dy_px: FloatArray
    x_s: FloatArray
    y_s: FloatArray
    d_s: FloatArray
    v_s: FloatArray


def _pixels(a: npt.ArrayLike, name: str) -> FloatArray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{name} must be (N, 2) pixel centres (u, v), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise InputError(f"{name} has non-finite pixel coordinates")
    return p


def image_motion(
    centre_a: npt.ArrayLike,
    centre_b: npt.ArrayLike,
    depth_m: npt.ArrayLike,
    fx: float,
    fy: float,
    dt: float,
) -> ImageMotion:
    """The paper's displacement and speed of detections from frame B (previous) to A (current).

    Args:
        centre_a, centre_b: (N, 2) detection centres (u, v) in px in the current / previous frame.
        depth_m: (N,) or scalar depth D of the person (m), e.g. the median depth in the mask.
        fx, fy: focal lengths (px).
        dt: time between the frames (s, > 0).
    """
    a = _pixels(centre_a, "centre_a")
    b = _pixels(centre_b, "centre_b")
    if a.shape != b.shape:
        raise InputError(f"centre_a {a.shape} and centre_b {b.shape} differ in shape")
    if not (dt > 0 and math.isfinite(dt)):
        raise InputError(f"dt must be > 0 s, got {dt!r}")
    if not (fx > 0 and fy > 0):
        raise InputError(f"focal lengths must be > 0 px, got fx={fx!r}, fy={fy!r}")
    d = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (a.shape[0],))
    if not (np.isfinite(d).all() and (d > 0).all()):
        raise InputError(f"depth must be finite and > 0 m, got {np.asarray(depth_m)!r}")
    dx = a[:, 0] - b[:, 0]
    dy = a[:, 1] - b[:, 1]
    xs = dx / fx * d
    ys = dy / fy * d
    ds = np.hypot(xs, ys)
    return ImageMotion(dx, dy, xs, ys, ds, ds / dt)


def camera_points(
    centres: npt.ArrayLike, depth_m: npt.ArrayLike, fx: float, cx: float
) -> FloatArray:
    """Pinhole: detection centres (N, 2) px + depth (m) -> (N, 2) ground-plane points in the
    camera's REP 103 body frame (x forward = depth, y left = -(u - cx) / fx * depth)."""
    c = _pixels(centres, "centres")
    d = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (c.shape[0],))
    return np.stack([d, -(c[:, 0] - cx) / fx * d], axis=1)


def detections_to_map(
    centres: npt.ArrayLike, depth_m: npt.ArrayLike, fx: float, cx: float, camera: Pose2
) -> FloatArray:
    """Detections -> (N, 2) map-frame positions, ``camera`` the optical centre's pose on the
    floor plane (map frame, yaw along the optical axis)."""
    return camera.apply(camera_points(centres, depth_m, fx, cx))


def image_motion_to_map(
    motion: ImageMotion,
    depth_a: npt.ArrayLike,
    depth_b: npt.ArrayLike,
    camera_yaw: float,
    dt: float,
) -> FloatArray:
    """(N, 2) map-frame velocity (m/s) from the image-plane displacement plus the depth change.

    The lateral part is the paper's ``x_S`` (camera x = right, so map direction yaw - 90 deg);
    the longitudinal part is ``(D_A - D_B)`` along the optical axis (yaw). ``y_S`` (vertical in
    the image) does not move a walking person on the floor and is ignored here.
    """
    da = np.asarray(depth_a, dtype=np.float64)
    db = np.asarray(depth_b, dtype=np.float64)
    fwd = (da - db) / dt
    lat = motion.x_s / dt
    c, s = math.cos(camera_yaw), math.sin(camera_yaw)
    return np.stack([fwd * c + lat * s, fwd * s - lat * c], axis=1)


# ---------------------------------------------------------------------------------------------
# Kalman tracks (eqs. 21-22)
# ---------------------------------------------------------------------------------------------


def transition(dt: float) -> FloatArray:
    """The constant-velocity transition F(dt) on [x, y, vx, vy]."""
    return np.array(
        [[1.0, 0.0, dt, 0.0], [0.0, 1.0, 0.0, dt], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def process_noise(dt: float, accel_noise: float) -> FloatArray:
    """Continuous white-noise-acceleration Q(dt) for [x, y, vx, vy]: per axis
    q [[dt^3/3, dt^2/2], [dt^2/2, dt]] with q = accel_noise^2 (m^2/s^3). Unlike the piecewise-
    constant model, it composes exactly: ten steps of 0.1 s give the covariance of one 1 s step,
    so predictions a horizon ahead are consistent with the per-frame filter."""
    q = accel_noise**2
    a, b, c = dt**3 / 3.0, dt**2 / 2.0, dt
    return q * np.array([[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]], dtype=np.float64)


_H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
_H_FULL = np.eye(4)


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Noise, gating and life-cycle parameters (SI units).

    Attributes:
        accel_noise: process noise: square root of the white acceleration's spectral density
            (m/s^1.5; 0.5 lets a walker's velocity drift by about 0.5 m/s (1 sigma) in 1 s).
        pos_std: measurement noise of a detected position (m).
        vel_std: measurement noise of an image-derived velocity (m/s).
        init_vel_std: prior std of a new track's velocity (m/s).
        gate: chi-square threshold on the squared Mahalanobis distance of the position
            innovation (99.9% for 2 degrees of freedom by default: at 10 Hz a 99% gate
            would drop a true detection every 10 s and start a duplicate track).
        confirm_hits: hits before a tentative track is confirmed.
        max_misses: consecutive missed frames before a confirmed track is dropped.
        max_age_s: time without an update before any track is dropped (s).
        birth_gate: a detection left over within this squared Mahalanobis distance of a track
            that found no detection this frame does not start a new track (it is that track's
            outlier; the track coasts and its grown covariance catches the next detection).
    """

    accel_noise: float = 0.5
    pos_std: float = 0.15
    vel_std: float = 0.3
    init_vel_std: float = 1.0
    gate: float = CHI2_2DOF_999
    confirm_hits: int = 2
    max_misses: int = 5
    max_age_s: float = 1.5
    birth_gate: float = 4.0 * CHI2_2DOF_999

    def __post_init__(self) -> None:
        for name in (
            "accel_noise",
            "pos_std",
            "vel_std",
            "init_vel_std",
            "gate",
            "max_age_s",
            "birth_gate",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"TrackerConfig.{name} must be a finite number > 0, got {v!r}")
        if self.confirm_hits < 1 or self.max_misses < 0:
            raise InputError(
                f"confirm_hits must be >= 1 and max_misses >= 0, got "
                f"{self.confirm_hits!r}, {self.max_misses!r}"
            )


@dataclass
class Track:
    """One person: Kalman state at time ``t`` and its life-cycle counters."""

    id: int
    t: float
    x: FloatArray  # (4,) [x, y, vx, vy]
    P: FloatArray  # (4, 4)
    config: TrackerConfig
    hits: int = 1
    misses: int = 0
    last_update: float = 0.0
    confirmed: bool = False
    history: list[tuple[float, float, float]] = field(default_factory=list)

    @property
    def position(self) -> FloatArray:
        """Estimated position (x, y), map frame (m)."""
        return self.x[:2].copy()

    @property
    def velocity(self) -> FloatArray:
        """Estimated velocity (vx, vy), map frame (m/s)."""
        return self.x[2:].copy()

    @property
    def speed(self) -> float:
        """Estimated speed (m/s)."""
        return float(math.hypot(self.x[2], self.x[3]))

    def predicted_state(self, horizon: float) -> tuple[FloatArray, FloatArray]:
        """Full state mean (4,) and covariance (4, 4) ``horizon`` seconds after ``t``."""
        F = transition(horizon)
        return F @ self.x, F @ self.P @ F.T + process_noise(horizon, self.config.accel_noise)

    def predict(self, horizon: float = 1.0) -> tuple[FloatArray, FloatArray]:
        """Position (2,) and its covariance (2, 2), ``horizon`` s after the track's time."""
        m, P = self.predicted_state(horizon)
        return m[:2], P[:2, :2]

    def predict_path(self, horizon: float = 1.0, steps: int = 5) -> tuple[FloatArray, FloatArray]:
        """Positions (steps + 1, 2) and covariances (steps + 1, 2, 2) from now to the horizon."""
        ts = np.linspace(0.0, horizon, steps + 1)
        means = np.empty((ts.size, 2))
        covs = np.empty((ts.size, 2, 2))
        for i, h in enumerate(ts):
            means[i], covs[i] = self.predict(float(h))
        return means, covs

    def _propagate(self, t: float) -> None:
        dt = t - self.t
        if dt > 0:
            F = transition(dt)
            self.x = F @ self.x
            self.P = F @ self.P @ F.T + process_noise(dt, self.config.accel_noise)
            self.t = t

    def _correct(self, z: FloatArray, H: FloatArray, R: FloatArray) -> None:
        y = z - H @ self.x
        S = H @ self.P @ H.T + R
        K = np.linalg.solve(S.T, (self.P @ H.T).T).T
        self.x = self.x + K @ y
        IKH = np.eye(4) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric PSD
        self.P = 0.5 * (self.P + self.P.T)


class PeopleTracker:
    """Multi-person tracker (see the module docstring). State lives here; call :meth:`update`
    once per camera frame, in time order."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        self.tracks: list[Track] = []
        self.t: float | None = None
        self._next_id = 1

    def _r_pos(self) -> FloatArray:
        return np.eye(2) * self.config.pos_std**2

    def _r_full(self) -> FloatArray:
        c = self.config
        return np.diag([c.pos_std**2, c.pos_std**2, c.vel_std**2, c.vel_std**2])

    def update(
        self, t: float, positions: npt.ArrayLike, velocities: npt.ArrayLike | None = None
    ) -> list[Track]:
        """Advance to time ``t`` (s) with this frame's detections and return the confirmed tracks.

        Args:
            positions: (N, 2) map-frame detection positions (m); N may be 0.
            velocities: optional (N, 2) image-derived velocities (m/s), fused as measurements.
        """
        z = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(z).all():
            raise InputError("positions contain non-finite values")
        vel: FloatArray | None = None
        if velocities is not None:
            vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
            if vel.shape != z.shape:
                raise InputError(f"velocities {vel.shape} do not match positions {z.shape}")
            if not np.isfinite(vel).all():
                raise InputError("velocities contain non-finite values")
        if self.t is not None and t < self.t:
            raise InputError(f"time went backwards: {t} < previous update {self.t}")
        self.t = float(t)
        for tr in self.tracks:
            tr._propagate(self.t)
        matches, unmatched_tracks, unmatched_dets, d2 = self._associate(z)
        cfg = self.config
        for ti, di in matches:
            tr = self.tracks[ti]
            if vel is not None:
                tr._correct(np.concatenate([z[di], vel[di]]), _H_FULL, self._r_full())
            else:
                tr._correct(z[di], _H_POS, self._r_pos())
            tr.hits += 1
            tr.misses = 0
            tr.last_update = self.t
            if tr.hits >= cfg.confirm_hits:
                tr.confirmed = True
            tr.history.append((self.t, float(tr.x[0]), float(tr.x[1])))
        for ti in unmatched_tracks:
            self.tracks[ti].misses += 1
        for di in unmatched_dets:
            if unmatched_tracks and min(d2[ti, di] for ti in unmatched_tracks) < cfg.birth_gate:
                continue
            x0 = np.zeros(4)
            x0[:2] = z[di]
            P0 = np.diag([cfg.pos_std**2, cfg.pos_std**2, cfg.init_vel_std**2, cfg.init_vel_std**2])
            if vel is not None:
                x0[2:] = vel[di]
                P0[2, 2] = P0[3, 3] = cfg.vel_std**2
            tr = Track(
                self._next_id,
                self.t,
                x0,
                P0,
                cfg,
                last_update=self.t,
                confirmed=cfg.confirm_hits <= 1,
            )
            tr.history.append((self.t, float(z[di, 0]), float(z[di, 1])))
            self._next_id += 1
            self.tracks.append(tr)
        self.tracks = [tr for tr in self.tracks if self._alive(tr)]
        return self.confirmed()

    def _alive(self, tr: Track) -> bool:
        assert self.t is not None
        if self.t - tr.last_update > self.config.max_age_s:
            return False
        if not tr.confirmed:
            return tr.misses == 0
        return tr.misses <= self.config.max_misses

    def _associate(
        self, z: FloatArray
    ) -> tuple[list[tuple[int, int]], list[int], list[int], FloatArray]:
        """GNN inside the gate: (matches (track, det), unmatched tracks, unmatched dets, d2)."""
        nt, nd = len(self.tracks), z.shape[0]
        if nt == 0 or nd == 0:
            return [], list(range(nt)), list(range(nd)), np.zeros((nt, nd))
        from scipy.optimize import linear_sum_assignment

        R = self._r_pos()
        d2 = np.empty((nt, nd))
        for i, tr in enumerate(self.tracks):
            S = tr.P[:2, :2] + R
            diff = z - tr.x[:2]
            d2[i] = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(S), diff)
        big = 1e12
        cost = np.where(d2 <= self.config.gate, d2, big)
        rows, cols = linear_sum_assignment(cost)
        matches = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < big]
        mt = {r for r, _ in matches}
        md = {c for _, c in matches}
        return (
            matches,
            [i for i in range(nt) if i not in mt],
            [j for j in range(nd) if j not in md],
            d2,
        )

    def confirmed(self) -> list[Track]:
        """The confirmed tracks (``confirm_hits`` detections or more): the people reported."""
        return [tr for tr in self.tracks if tr.confirmed]

    def predictions(
        self, horizon: float = 1.0, steps: int = 5, t: float | None = None
    ) -> list[tuple[int, FloatArray, FloatArray]]:
        """For each confirmed track: (id, positions (steps + 1, 2), covariances) from time ``t``
        (default: the last update) to ``t + horizon``."""
        out = []
        for tr in self.confirmed():
            lead = 0.0 if t is None else max(0.0, t - tr.t)
            ts = lead + np.linspace(0.0, horizon, steps + 1)
            means = np.empty((ts.size, 2))
            covs = np.empty((ts.size, 2, 2))
            for i, h in enumerate(ts):
                means[i], covs[i] = tr.predict(float(h))
            out.append((tr.id, means, covs))
        return out
