"""Rigid transforms in the plane (SE2) and in space (SE3), REP 103 conventions.

Angles are radians, wrapped to (-pi, pi]; distances are metres. Quaternions are (x, y, z, w),
as in ROS and the TUM trajectory format.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from augmap.typing import FloatArray


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def wrap_angles(a: npt.ArrayLike) -> FloatArray:
    """Vectorised :func:`wrap_angle`."""
    arr = np.asarray(a, dtype=np.float64)
    w = np.fmod(arr + np.pi, 2.0 * np.pi)
    w = np.where(w <= 0.0, w + 2.0 * np.pi, w)
    return np.asarray(w - np.pi, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Pose2:
    """A pose in the plane: translation (x, y) in metres and heading yaw in radians.

    ``a @ b`` (or ``a.compose(b)``) is the pose b expressed in a's parent frame (a (+) b).
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", float(self.x))
        object.__setattr__(self, "y", float(self.y))
        object.__setattr__(self, "yaw", wrap_angle(float(self.yaw)))

    @staticmethod
    def identity() -> Pose2:
        """The identity pose (0, 0, 0)."""
        return Pose2(0.0, 0.0, 0.0)

    @staticmethod
    def from_matrix(m: npt.ArrayLike) -> Pose2:
        """From a 3x3 homogeneous matrix."""
        a = np.asarray(m, dtype=np.float64)
        return Pose2(a[0, 2], a[1, 2], math.atan2(a[1, 0], a[0, 0]))

    def as_matrix(self) -> FloatArray:
        """3x3 homogeneous matrix."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    def as_array(self) -> FloatArray:
        """(x, y, yaw) as a float64 array."""
        return np.array([self.x, self.y, self.yaw])

    def compose(self, other: Pose2) -> Pose2:
        """self (+) other."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            self.yaw + other.yaw,
        )

    def __matmul__(self, other: Pose2) -> Pose2:
        return self.compose(other)

    def inverse(self) -> Pose2:
        """The inverse transform: ``p.inverse() @ p`` is the identity."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2(-c * self.x - s * self.y, s * self.x - c * self.y, -self.yaw)

    def between(self, other: Pose2) -> Pose2:
        """self^-1 (+) other: other expressed in self's frame."""
        return self.inverse().compose(other)

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        """Transform (N, 2) points from this pose's frame into its parent frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = np.empty_like(p)
        out[:, 0] = c * p[:, 0] - s * p[:, 1] + self.x
        out[:, 1] = s * p[:, 0] + c * p[:, 1] + self.y
        return out

    def translation_norm(self) -> float:
        """Length of the translation (m)."""
        return math.hypot(self.x, self.y)


# ----------------------------------------------------------------------------------------------
# Pose3 helpers: plain 4x4 numpy matrices.


def quat_to_matrix(q: npt.ArrayLike) -> FloatArray:
    """3x3 rotation matrix from a quaternion (x, y, z, w); normalised first."""
    x, y, z, w = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(4))
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: npt.ArrayLike) -> FloatArray:
    """Quaternion (x, y, z, w) with w >= 0 from a 3x3 rotation matrix."""
    m = np.asarray(r, dtype=np.float64)[:3, :3]
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w = 0.25 * s
        x = (m[2, 1] - m[1, 2]) / s
        y = (m[0, 2] - m[2, 0]) / s
        z = (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w = (m[2, 1] - m[1, 2]) / s
        x = 0.25 * s
        y = (m[0, 1] + m[1, 0]) / s
        z = (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w = (m[0, 2] - m[2, 0]) / s
        x = (m[0, 1] + m[1, 0]) / s
        y = 0.25 * s
        z = (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w = (m[1, 0] - m[0, 1]) / s
        x = (m[0, 2] + m[2, 0]) / s
        y = (m[1, 2] + m[2, 1]) / s
        z = 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def yaw_to_quat(yaw: float) -> FloatArray:
    """Quaternion (x, y, z, w) of a rotation by yaw about +z."""
    return np.array([0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)])


def quat_to_yaw(q: npt.ArrayLike) -> float:
    """Heading (rotation about +z) of a quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(4))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose3_matrix(
    translation: npt.ArrayLike = (0.0, 0.0, 0.0), quat: npt.ArrayLike = (0.0, 0.0, 0.0, 1.0)
) -> FloatArray:
    """4x4 homogeneous matrix from a translation and a quaternion (x, y, z, w)."""
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(quat)
    m[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return m


def pose3_inverse(m: npt.ArrayLike) -> FloatArray:
    """Inverse of a rigid 4x4 transform."""
    a = np.asarray(m, dtype=np.float64)
    out = np.eye(4)
    r = a[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ a[:3, 3]
    return out


def matrix_yaw(m: npt.ArrayLike) -> float:
    """Heading of a 3x3 rotation or 4x4 transform: the angle of its x axis projected on xy."""
    a = np.asarray(m, dtype=np.float64)
    return math.atan2(a[1, 0], a[0, 0])


def pose3_to_pose2(m: npt.ArrayLike) -> Pose2:
    """Project a 4x4 transform onto the plane: (x, y) and the heading about +z."""
    a = np.asarray(m, dtype=np.float64)
    return Pose2(a[0, 3], a[1, 3], matrix_yaw(a))


def pose2_to_pose3(p: Pose2, z: float = 0.0) -> FloatArray:
    """4x4 transform of a planar pose at height z."""
    return pose3_matrix((p.x, p.y, z), yaw_to_quat(p.yaw))


def transform_points3(m: npt.ArrayLike, points: npt.ArrayLike) -> FloatArray:
    """Apply a 4x4 transform to (N, 3) points."""
    a = np.asarray(m, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.asarray(p @ a[:3, :3].T + a[:3, 3], dtype=np.float64)
