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
        source: ``"marker"`` or ``"manual"``.
        tilt: rotation (rad) that was discarded to make the estimate vertical (marker only).
        stamp: when it was made (s, time.time() unless given).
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


class HmdAlignment:
    """The headset's alignment to the robot map, with its tracking state and epochs.

    Example::

        align = HmdAlignment(marker_on_robot=T_base_marker)
        align.from_marker(T_hmd_marker, robot_pose)     # -> tracking, epoch 1
        T = align.transform()                           # map <- hmd
        align.mark_lost("headset lost tracking")        # observations now refused
    """

    def __init__(
        self, marker_on_robot: npt.ArrayLike | None = None, max_tilt: float = math.radians(15.0)
    ) -> None:
        self.marker_on_robot = (
            np.eye(4) if marker_on_robot is None else _as_pose3(marker_on_robot, "marker_on_robot")
        )
        self.max_tilt = float(max_tilt)
        self.state = AlignmentState.UNINITIALISED
        self.reason = "not aligned yet: look at the marker on the robot, or align by hand"
        self._epochs: dict[int, Alignment] = {}
        self._current: int | None = None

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

    # -- changes -----------------------------------------------------------------------------
    def _set(
        self,
        x: float,
        y: float,
        z: float,
        yaw: float,
        source: str,
        tilt: float,
        stamp: float | None,
        new_epoch: bool | None,
    ) -> Alignment:
        vals = (x, y, z, yaw)
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"alignment values must be finite, got {vals}")
        start_new = (not self.tracking) if new_epoch is None else new_epoch
        if start_new or self._current is None:
            epoch = max(self._epochs, default=0) + 1
            version = 0
        else:
            epoch = self._current
            version = self._epochs[epoch].version + 1
        a = Alignment(
            epoch,
            version,
            float(x),
            float(y),
            float(z),
            float(Pose2(0, 0, yaw).yaw),
            source,
            float(tilt),
            time.time() if stamp is None else float(stamp),
        )
        self._epochs[epoch] = a
        self._current = epoch
        self.state = AlignmentState.TRACKING
        self.reason = f"aligned by {source}"
        return a

    def from_marker(
        self,
        marker_in_hmd: npt.ArrayLike,
        robot_in_map: Pose2 | npt.ArrayLike,
        stamp: float | None = None,
        new_epoch: bool | None = None,
    ) -> Alignment:
        """Align from a marker sighting: starts a new epoch unless tracking (then refines it).

        Raises :class:`InputError` when the sighting is tilted by more than ``max_tilt``
        (a bad detection, or a headset frame that is not gravity-aligned).
        """
        x, y, z, yaw, tilt = marker_alignment(marker_in_hmd, robot_in_map, self.marker_on_robot)
        if tilt > self.max_tilt:
            raise InputError(
                f"marker sighting tilted by {math.degrees(tilt):.1f} deg "
                f"(> {math.degrees(self.max_tilt):.1f}): rejected"
            )
        return self._set(x, y, z, yaw, "marker", tilt, stamp, new_epoch)

    def set_manual(
        self,
        x: float,
        y: float,
        yaw: float,
        z: float = 0.0,
        stamp: float | None = None,
        new_epoch: bool | None = None,
    ) -> Alignment:
        """Align by hand (map <- hmd as x, y, yaw and height offset z)."""
        return self._set(x, y, z, yaw, "manual", 0.0, stamp, new_epoch)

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
