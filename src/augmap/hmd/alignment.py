"""The map <- headset transform, from an AR marker on the robot, and the tracking state.

The headset runs its own visual SLAM in its own world frame (z up after :mod:`augmap.hmd.mesh`).
The wearer looks at a marker fixed on the robot; the headset reports the marker's pose in its
frame, ``T_hmd_marker``. With the robot's pose in the map (from SLAM) and the marker's fixed
offset on the robot ``T_robot_marker``::

    T_map_hmd = T_map_robot @ T_robot_marker @ inv(T_hmd_marker)

Both frames are gravity-aligned, so the estimate is reduced to a rotation about the vertical plus
a translation (the closest such transform; the discarded tilt is reported, and a large one is
refused as a bad marker detection).

States: ``uninitialised`` (no alignment yet), ``tracking``, ``lost`` (the headset reported lost
tracking). Observations are refused while not tracking, with the reason, until the alignment is
re-initialised by the marker or by hand.

Epochs: each (re-)initialisation from uninitialised or lost starts a new *epoch* (after a loss the
headset may have relocalised into a different frame). A new marker sighting while tracking
*refines* the current epoch instead: it is a better estimate of the same transform, so everything
observed in that epoch is re-projected with it (see :class:`augmap.hmd.sensor.HmdMapper`).

Refinement is a filter over the epoch's measurements, not the last sighting: each sighting (and
each verified match of the headset's mesh against the robot map, :mod:`augmap.hmd.registration`)
is an estimate of map <- hmd with a covariance, and they are fused in the tangent space of
SE(2) (a Kalman update, right perturbations). A sighting's covariance follows from the marker's
pose noise and the robot pose's noise carried through the lever arm between the marker and the
headset frame's origin (adjoints): a sighting far from the origin pins the yaw but not the
translation, one near it the other way round. The estimate is allowed to drift slowly between
measurements (the headset's tracking and the robot's SLAM both drift), so old measurements fade.
A measurement inconsistent with the estimate (Mahalanobis distance beyond the 99.9 % gate of
three degrees of freedom) is rejected as a bad detection; three consecutive rejected sightings
that agree with each other mean the headset frame jumped (it relocalised without saying so),
and start a new epoch.

The epoch's published alignment (its ``version``, what sweeps are re-projected with) changes
only when the fused estimate moved by more than ``publish_tolerance`` at ``lever`` metres from
the origin, so a stream of sightings does not re-project the layer for sub-cell changes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError, StateError
from augmap.geometry import Pose2, pose2_to_pose3, pose3_inverse
from augmap.typing import FloatArray


class AlignmentState(StrEnum):
    """Tracking state of the headset relative to the robot map."""

    UNINITIALISED = "uninitialised"
    TRACKING = "tracking"
    LOST = "lost"


def _as_pose3(m: npt.ArrayLike, what: str) -> FloatArray:
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.isfinite(a).all():
        raise InputError(f"{what} must be a finite 4x4 matrix, got shape {a.shape}")
    r = a[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
        raise InputError(f"{what}: the 3x3 part is not a rotation")
    if not np.allclose(a[3], [0, 0, 0, 1]):
        raise InputError(f"{what}: last row must be 0 0 0 1")
    return a


@dataclass(frozen=True, slots=True)
class Alignment:
    """One estimate of map <- hmd: a rotation ``yaw`` about z and a translation (x, y, z).

    Attributes:
        epoch: the tracking epoch this estimate belongs to.
        version: how many times the epoch was refined (0 = first estimate).
        x, y, z: translation (m); yaw: rad.
        source: ``"marker"``, ``"map"`` (a verified match against the robot map), both joined
            with ``+`` when fused, or ``"manual"``.
        tilt: rotation (rad) that was discarded to make the estimate vertical (marker only).
        stamp: when it was made (s, time.time() unless given).
        cov: covariance (row-major 3 x 3) of (x, y, yaw) in the estimate's own frame (right
            perturbation: x, y along the headset frame's axes); empty for a manual alignment.
        measurements: how many measurements were fused into it.
    """

    epoch: int
    version: int
    x: float
    y: float
    z: float
    yaw: float
    source: str
    tilt: float = 0.0
    stamp: float = 0.0
    cov: tuple[float, ...] = ()
    measurements: int = 0

    @property
    def sigma(self) -> tuple[float, float] | None:
        """(translation sigma (m, the larger axis), yaw sigma (rad)), or None when unknown."""
        if len(self.cov) != 9:
            return None
        c = np.asarray(self.cov).reshape(3, 3)
        return float(math.sqrt(max(np.linalg.eigvalsh(c[:2, :2])))), float(math.sqrt(c[2, 2]))

    def matrix(self) -> FloatArray:
        """4x4 map <- hmd."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        m = np.eye(4)
        m[:2, :2] = [[c, -s], [s, c]]
        m[:3, 3] = [self.x, self.y, self.z]
        return m

    def as_dict(self) -> dict[str, object]:
        """The alignment as a JSON object (epoch, version, pose, source, tilt, stamp)."""
        return {
            "epoch": self.epoch,
            "version": self.version,
            "x": self.x,
            "y": self.y,
            "z": self.z,
            "yaw": self.yaw,
            "source": self.source,
            "tilt": self.tilt,
            "stamp": self.stamp,
            "sigma_xy": None if self.sigma is None else self.sigma[0],
            "sigma_yaw": None if self.sigma is None else self.sigma[1],
            "measurements": self.measurements,
        }


def vertical_part(m: npt.ArrayLike) -> tuple[float, float, float, float, float]:
    """(x, y, z, yaw, tilt) of the rotation-about-z transform closest to a 4x4 rigid transform.

    ``yaw`` maximises trace(Rz(yaw)^T R) (the Frobenius-closest rotation about z); ``tilt`` is
    the angle between R's z axis and the vertical.
    """
    a = np.asarray(m, dtype=np.float64)
    r = a[:3, :3]
    yaw = math.atan2(r[1, 0] - r[0, 1], r[0, 0] + r[1, 1])
    tilt = math.acos(max(-1.0, min(1.0, float(r[2, 2]))))
    return float(a[0, 3]), float(a[1, 3]), float(a[2, 3]), yaw, tilt


def marker_alignment(
    marker_in_hmd: npt.ArrayLike,
    robot_in_map: Pose2 | npt.ArrayLike,
    marker_on_robot: npt.ArrayLike | None = None,
) -> tuple[float, float, float, float, float]:
    """map <- hmd from one marker sighting, reduced about the vertical: (x, y, z, yaw, tilt).

    Args:
        marker_in_hmd: 4x4 pose of the marker in the headset frame (``T_hmd_marker``).
        robot_in_map: the robot's pose in the map (Pose2 on the floor, or a 4x4).
        marker_on_robot: 4x4 fixed pose of the marker in the robot's base frame.
    """
    t_hm = _as_pose3(marker_in_hmd, "marker_in_hmd")
    t_mr = (
        pose2_to_pose3(robot_in_map)
        if isinstance(robot_in_map, Pose2)
        else _as_pose3(robot_in_map, "robot_in_map")
    )
    t_rk = np.eye(4) if marker_on_robot is None else _as_pose3(marker_on_robot, "marker_on_robot")
    return vertical_part(t_mr @ t_rk @ pose3_inverse(t_hm))


def se2_adjoint(x: float, y: float, yaw: float) -> FloatArray:
    """3 x 3 adjoint of the planar pose (x, y, yaw), on (vx, vy, omega) perturbations."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, y], [s, c, -x], [0.0, 0.0, 1.0]])


def sighting_covariance(
    marker_in_hmd: tuple[float, float, float],
    robot_to_hmd: tuple[float, float, float],
    marker_sigma: tuple[float, float],
    robot_sigma: tuple[float, float],
) -> FloatArray:
    """Covariance of map <- hmd from one sighting (right perturbation, the estimate's frame).

    A marker pose measured with noise xi in the marker's frame (sigma marker_sigma on x, y and
    yaw) moves map <- hmd by Ad(T_hmd_marker) xi; the robot pose's noise eta (in the robot's
    frame) by Ad(T_hmd_robot) eta. Both are planar poses (x, y, yaw).
    """
    am = se2_adjoint(*marker_in_hmd)
    ar = se2_adjoint(*robot_to_hmd)
    sm = np.diag([marker_sigma[0] ** 2, marker_sigma[0] ** 2, marker_sigma[1] ** 2])
    sr = np.diag([robot_sigma[0] ** 2, robot_sigma[0] ** 2, robot_sigma[1] ** 2])
    return np.asarray(am @ sm @ am.T + ar @ sr @ ar.T, dtype=np.float64)


#: 99.9 % quantile of the chi-square distribution with 3 degrees of freedom.
GATE_3DOF = 16.27


@dataclass(slots=True)
class _Filter:
    """The fused estimate of one epoch (mean x, y, z, yaw; covariance P of x, y, yaw)."""

    x: float
    y: float
    z: float
    yaw: float
    p: FloatArray
    stamp: float
    count: int
    sources: set[str]
    rejected: list[tuple[float, float, float, float, FloatArray, float]]


class HmdAlignment:
    """The headset's alignment to the robot map, with its tracking state and epochs.

    Example::

        align = HmdAlignment(marker_on_robot=T_base_marker)
        align.from_marker(T_hmd_marker, robot_pose)     # -> tracking, epoch 1
        align.from_marker(T_hmd_marker2, robot_pose2)   # fused: epoch 1 refined
        T = align.transform()                           # map <- hmd
        align.mark_lost("headset lost tracking")        # observations now refused

    Args:
        marker_on_robot: 4x4 pose of the marker in the robot's base frame.
        max_tilt: a sighting tilted more than this (rad) is refused as a bad detection.
        marker_sigma: (m, rad) noise of one marker pose: about 1 cm and 0.5 degrees for a
            15 cm fiducial seen from 1-3 m by a headset camera (the sighting model of the
            simulator uses the same figures).
        robot_sigma: (m, rad) noise of the robot pose a sighting is paired with (its SLAM
            estimate against its own map), unless a sighting gives its own.
        drift: (m, rad) per minute: how fast the true map <- hmd may wander (the headset's
            tracking drift and the robot's SLAM drift), which lets old measurements fade.
        publish_tolerance: (m) the published alignment changes when the estimate moved by
            more than this at ``lever`` m from the origin (half a 5 cm cell).
        lever: (m) the reach of the headset layer used for ``publish_tolerance``.
    """

    def __init__(
        self,
        marker_on_robot: npt.ArrayLike | None = None,
        max_tilt: float = math.radians(15.0),
        marker_sigma: tuple[float, float] = (0.01, math.radians(0.5)),
        robot_sigma: tuple[float, float] = (0.02, math.radians(0.3)),
        drift: tuple[float, float] = (0.02, math.radians(0.1)),
        publish_tolerance: float = 0.025,
        lever: float = 10.0,
    ) -> None:
        self.marker_on_robot = (
            np.eye(4) if marker_on_robot is None else _as_pose3(marker_on_robot, "marker_on_robot")
        )
        self.max_tilt = float(max_tilt)
        for name, v in (("marker_sigma", marker_sigma), ("robot_sigma", robot_sigma)):
            if not all(math.isfinite(x) and x > 0 for x in v):
                raise InputError(f"{name} must be two positive numbers, got {v!r}")
        if not all(math.isfinite(x) and x >= 0 for x in drift):
            raise InputError(f"drift must be two numbers >= 0, got {drift!r}")
        if not (publish_tolerance >= 0 and lever > 0):
            raise InputError("publish_tolerance must be >= 0 and lever > 0")
        self.marker_sigma = (float(marker_sigma[0]), float(marker_sigma[1]))
        self.robot_sigma = (float(robot_sigma[0]), float(robot_sigma[1]))
        self.drift = (float(drift[0]), float(drift[1]))
        self.publish_tolerance = float(publish_tolerance)
        self.lever = float(lever)
        self.state = AlignmentState.UNINITIALISED
        self.reason = "not aligned yet: look at the marker on the robot, or align by hand"
        self._epochs: dict[int, Alignment] = {}
        self._filters: dict[int, _Filter] = {}
        self._current: int | None = None
        self.rejected = 0

    # -- queries -----------------------------------------------------------------------------
    @property
    def current(self) -> Alignment | None:
        """The alignment in force (also while lost: the last one), or None."""
        return None if self._current is None else self._epochs[self._current]

    @property
    def epochs(self) -> dict[int, Alignment]:
        """Latest alignment of every epoch, by epoch id."""
        return dict(self._epochs)

    @property
    def tracking(self) -> bool:
        """True while the headset tracks (its alignment can be used)."""
        return self.state is AlignmentState.TRACKING

    def require_tracking(self) -> Alignment:
        """The current alignment, or :class:`StateError` with the reason it cannot be used."""
        if self.state is not AlignmentState.TRACKING or self._current is None:
            raise StateError(f"headset alignment is {self.state.value}: {self.reason}")
        return self._epochs[self._current]

    def transform(self) -> FloatArray:
        """4x4 map <- hmd of the current epoch (raises :class:`StateError` unless tracking)."""
        return self.require_tracking().matrix()

    def transform_of(self, epoch: int) -> FloatArray:
        """4x4 map <- hmd of any epoch, as last refined."""
        if epoch not in self._epochs:
            raise InputError(f"unknown alignment epoch {epoch}")
        return self._epochs[epoch].matrix()

    def estimate(self) -> tuple[float, float, float, FloatArray] | None:
        """The current epoch's fused (x, y, yaw, covariance 3 x 3), unpublished changes
        included; None without measurements (a manual alignment)."""
        f = None if self._current is None else self._filters.get(self._current)
        if f is None:
            return None
        return f.x, f.y, f.yaw, f.p.copy()

    # -- changes -----------------------------------------------------------------------------
    def _publish(self, epoch: int, f: _Filter, source: str, tilt: float, force: bool) -> Alignment:
        old = self._epochs.get(epoch)
        cov = tuple(float(v) for v in f.p.reshape(-1))
        if old is not None and not force:
            moved = math.hypot(f.x - old.x, f.y - old.y) + self.lever * abs(
                Pose2(0, 0, f.yaw - old.yaw).yaw
            )
            if moved <= self.publish_tolerance:
                return old
        a = Alignment(
            epoch,
            0 if old is None else old.version + 1,
            f.x,
            f.y,
            f.z,
            float(Pose2(0, 0, f.yaw).yaw),
            source,
            float(tilt),
            f.stamp,
            cov,
            f.count,
        )
        self._epochs[epoch] = a
        return a

    def _start(self, epoch: int | None) -> int:
        if epoch is None:
            epoch = max(self._epochs, default=0) + 1
        self._current = epoch
        self.state = AlignmentState.TRACKING
        return epoch

    def measure(
        self,
        x: float,
        y: float,
        yaw: float,
        cov: npt.ArrayLike,
        source: str = "map",
        z: float | None = None,
        stamp: float | None = None,
        new_epoch: bool | None = None,
        tilt: float = 0.0,
    ) -> Alignment:
        """Fuse one estimate of map <- hmd with its covariance (3 x 3, right perturbation).

        Starts a new epoch unless tracking (or as ``new_epoch`` says). Raises
        :class:`InputError` when the estimate is inconsistent with the epoch's (the gate).
        Returns the epoch's published alignment.
        """
        c = np.asarray(cov, dtype=np.float64)
        vals = (x, y, yaw) + (() if z is None else (z,))
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"alignment values must be finite, got {vals}")
        if c.shape != (3, 3) or not np.isfinite(c).all() or np.linalg.eigvalsh(c).min() <= 0:
            raise InputError("an alignment measurement needs a positive definite 3 x 3 covariance")
        t = time.time() if stamp is None else float(stamp)
        start_new = (not self.tracking) if new_epoch is None else new_epoch
        f = None if (start_new or self._current is None) else self._filters.get(self._current)
        if f is None:
            epoch = self._start(None if start_new or self._current is None else self._current)
            f = _Filter(x, y, 0.0 if z is None else z, yaw, c.copy(), t, 1, {source}, [])
            self._filters[epoch] = f
            self.reason = f"aligned by {source}"
            return self._publish(epoch, f, source, tilt, force=True)
        cur = self._current
        assert cur is not None
        epoch = cur
        # drift since the last measurement, then the Kalman update in the estimate's frame
        dt = max(0.0, t - f.stamp) / 60.0
        p = f.p + np.diag([self.drift[0] ** 2, self.drift[0] ** 2, self.drift[1] ** 2]) * dt
        cy, sy = math.cos(f.yaw), math.sin(f.yaw)
        dx, dy = x - f.x, y - f.y
        e = np.array([cy * dx + sy * dy, -sy * dx + cy * dy, Pose2(0, 0, yaw - f.yaw).yaw])
        s_mat = p + c
        d2 = float(e @ np.linalg.solve(s_mat, e))
        if d2 > GATE_3DOF:
            self.rejected += 1
            f.rejected.append((x, y, 0.0 if z is None else z, yaw, c, t))
            if len(f.rejected) >= 3 and _agree(f.rejected[-3:]):
                # three consecutive sightings agree with each other, not with the estimate:
                # the headset frame jumped; start a new epoch from them
                rx, ry, rz, ryaw, rc, rt = f.rejected[-3]
                self.measure(rx, ry, ryaw, rc, source, rz, rt, new_epoch=True)
                for m in f.rejected[-2:]:
                    self.measure(m[0], m[1], m[3], m[4], source, m[2], m[5])
                self.reason = "the headset frame jumped (sightings disagree with the alignment)"
                return self._epochs[self._current]  # type: ignore[index]
            raise InputError(
                f"{source} measurement rejected: {math.hypot(dx, dy):.3f} m and "
                f"{math.degrees(abs(e[2])):.2f} deg from the current alignment (Mahalanobis "
                f"distance squared {d2:.1f} > {GATE_3DOF})"
            )
        f.rejected.clear()
        k = p @ np.linalg.inv(s_mat)
        dl = k @ e
        f.x += cy * dl[0] - sy * dl[1]
        f.y += sy * dl[0] + cy * dl[1]
        f.yaw = float(Pose2(0, 0, f.yaw + dl[2]).yaw)
        p = (np.eye(3) - k) @ p
        f.p = 0.5 * (p + p.T)
        if z is not None:
            f.z += (z - f.z) / (f.count + 1)
        f.count += 1
        f.stamp = t
        f.sources.add(source)
        self.reason = f"aligned by {'+'.join(sorted(f.sources))} ({f.count} measurements)"
        return self._publish(epoch, f, "+".join(sorted(f.sources)), tilt, force=False)

    def from_marker(
        self,
        marker_in_hmd: npt.ArrayLike,
        robot_in_map: Pose2 | npt.ArrayLike,
        stamp: float | None = None,
        new_epoch: bool | None = None,
        robot_sigma: tuple[float, float] | None = None,
        marker_sigma: tuple[float, float] | None = None,
    ) -> Alignment:
        """Align from a marker sighting: starts a new epoch unless tracking (then fuses it).

        ``robot_sigma`` / ``marker_sigma`` (m, rad) override the defaults for this sighting (a
        SLAM covariance; a far, small or oblique marker is noisier).

        Raises :class:`InputError` when the sighting is tilted by more than ``max_tilt``
        (a bad detection, or a headset frame that is not gravity-aligned), or when it is
        inconsistent with the epoch's estimate (the gate; see the module docstring).
        """
        t_hm = _as_pose3(marker_in_hmd, "marker_in_hmd")
        t_mr = (
            pose2_to_pose3(robot_in_map)
            if isinstance(robot_in_map, Pose2)
            else _as_pose3(robot_in_map, "robot_in_map")
        )
        x, y, z, yaw, tilt = vertical_part(t_mr @ self.marker_on_robot @ pose3_inverse(t_hm))
        if tilt > self.max_tilt:
            raise InputError(
                f"marker sighting tilted by {math.degrees(tilt):.1f} deg "
                f"(> {math.degrees(self.max_tilt):.1f}): rejected"
            )
        mx, my, _, myaw, _ = vertical_part(t_hm)
        rx, ry, _, ryaw, _ = vertical_part(t_hm @ pose3_inverse(self.marker_on_robot))
        cov = sighting_covariance(
            (mx, my, myaw),
            (rx, ry, ryaw),
            marker_sigma or self.marker_sigma,
            robot_sigma or self.robot_sigma,
        )
        return self.measure(x, y, yaw, cov, "marker", z, stamp, new_epoch, tilt)

    def set_manual(
        self,
        x: float,
        y: float,
        yaw: float,
        z: float = 0.0,
        stamp: float | None = None,
        new_epoch: bool | None = None,
    ) -> Alignment:
        """Align by hand (map <- hmd as x, y, yaw and height offset z).

        A person's alignment replaces the epoch's fused estimate; later measurements start a
        new one from scratch.
        """
        vals = (x, y, z, yaw)
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"alignment values must be finite, got {vals}")
        start_new = (not self.tracking) if new_epoch is None else new_epoch
        epoch = self._start(None if start_new or self._current is None else self._current)
        old = self._epochs.get(epoch)
        self._filters.pop(epoch, None)
        a = Alignment(
            epoch,
            0 if old is None else old.version + 1,
            float(x),
            float(y),
            float(z),
            float(Pose2(0, 0, yaw).yaw),
            "manual",
            0.0,
            time.time() if stamp is None else float(stamp),
        )
        self._epochs[epoch] = a
        self.reason = "aligned by manual"
        return a

    def mark_lost(self, reason: str = "the headset reported lost tracking") -> None:
        """Tracking lost: observations are refused until re-initialised."""
        if self.state is AlignmentState.UNINITIALISED:
            return
        self.state = AlignmentState.LOST
        self.reason = f"{reason}; re-align with the marker or by hand"

    def correct_epoch(
        self, epoch: int, x: float, y: float, yaw: float, z: float = 0.0
    ) -> Alignment:
        """Replace the alignment of a past (or the current) epoch, e.g. after a manual fix.

        The tracking state does not change; observations of that epoch re-project with it.
        """
        if epoch not in self._epochs:
            raise InputError(f"unknown alignment epoch {epoch}")
        old = self._epochs[epoch]
        self._filters.pop(epoch, None)
        a = Alignment(
            epoch,
            old.version + 1,
            float(x),
            float(y),
            float(z),
            float(Pose2(0, 0, yaw).yaw),
            "manual",
            0.0,
            time.time(),
        )
        self._epochs[epoch] = a
        return a


def _agree(ms: list[tuple[float, float, float, float, FloatArray, float]]) -> bool:
    """Whether measurements (x, y, z, yaw, cov, stamp) are consistent with each other."""
    x0, y0, _, yaw0, c0, _ = ms[0]
    for x, y, _, yaw, c, _ in ms[1:]:
        cy, sy = math.cos(yaw0), math.sin(yaw0)
        dx, dy = x - x0, y - y0
        e = np.array([cy * dx + sy * dy, -sy * dx + cy * dy, Pose2(0, 0, yaw - yaw0).yaw])
        if float(e @ np.linalg.solve(c0 + c, e)) > GATE_3DOF:
            return False
    return True
