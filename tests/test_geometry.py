"""Group identities of SE2 and the SE3 helpers."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from augmap.geometry import (
    Pose2,
    matrix_to_quat,
    matrix_yaw,
    pose2_to_pose3,
    pose3_inverse,
    pose3_matrix,
    pose3_to_pose2,
    quat_to_matrix,
    quat_to_yaw,
    transform_points3,
    wrap_angle,
    wrap_angles,
    yaw_to_quat,
)

coord = st.floats(-100, 100, allow_nan=False)
angle = st.floats(-20, 20, allow_nan=False)
poses = st.builds(Pose2, coord, coord, angle)


def close(a: Pose2, b: Pose2, tol: float = 1e-7) -> bool:
    return abs(a.x - b.x) < tol and abs(a.y - b.y) < tol and abs(wrap_angle(a.yaw - b.yaw)) < tol


@given(angle)
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert math.isclose(float(wrap_angles([a])[0]), w, abs_tol=1e-12)


def test_wrap_angle_pi_boundary() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == math.pi


@given(poses, poses, poses)
def test_compose_is_associative(a: Pose2, b: Pose2, c: Pose2) -> None:
    assert close((a @ b) @ c, a @ (b @ c), 1e-6)


@given(poses)
def test_inverse_gives_identity(a: Pose2) -> None:
    assert close(a @ a.inverse(), Pose2.identity(), 1e-6)
    assert close(a.inverse() @ a, Pose2.identity(), 1e-6)


@given(poses, poses)
def test_between_recovers_relative_pose(a: Pose2, b: Pose2) -> None:
    assert close(a @ a.between(b), b, 1e-6)


@given(poses, poses)
def test_compose_matches_matrices(a: Pose2, b: Pose2) -> None:
    m = a.as_matrix() @ b.as_matrix()
    assert close(Pose2.from_matrix(m), a @ b, 1e-6)


@given(poses, st.lists(st.tuples(coord, coord), min_size=1, max_size=20))
def test_apply_matches_matrix(a: Pose2, pts: list[tuple[float, float]]) -> None:
    p = np.asarray(pts)
    h = np.c_[p, np.ones(len(p))] @ a.as_matrix().T
    np.testing.assert_allclose(a.apply(p), h[:, :2], atol=1e-8)
    np.testing.assert_allclose(a.inverse().apply(a.apply(p)), p, atol=1e-7)


@given(st.floats(-math.pi, math.pi), coord, coord)
def test_quaternion_yaw_round_trip(yaw: float, x: float, y: float) -> None:
    q = yaw_to_quat(yaw)
    assert abs(wrap_angle(quat_to_yaw(q) - yaw)) < 1e-9
    m = pose3_matrix((x, y, 1.5), q)
    p2 = pose3_to_pose2(m)
    assert close(p2, Pose2(x, y, yaw), 1e-7)
    assert abs(wrap_angle(matrix_yaw(m) - yaw)) < 1e-9
    np.testing.assert_allclose(pose2_to_pose3(p2, 1.5), m, atol=1e-9)


@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1))
def test_quaternion_matrix_round_trip(q: list[float]) -> None:
    qq = np.asarray(q) / np.linalg.norm(q)
    r = quat_to_matrix(qq)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(r) > 0
    back = matrix_to_quat(r)
    assert np.allclose(back, qq, atol=1e-7) or np.allclose(back, -qq, atol=1e-7)


def test_pose3_inverse_and_points() -> None:
    m = pose3_matrix((1.0, 2.0, 3.0), matrix_to_quat(quat_to_matrix([0.1, 0.2, 0.3, 0.9])))
    np.testing.assert_allclose(m @ pose3_inverse(m), np.eye(4), atol=1e-12)
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    out = transform_points3(m, pts)
    np.testing.assert_allclose(out[0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(transform_points3(pose3_inverse(m), out), pts, atol=1e-12)


def test_public_api_names_resolve() -> None:
    import subprocess
    import sys

    import augmap

    # the lazy names are not imported by `import augmap` itself (fast CLI start-up)
    code = "import sys, augmap; print('augmap.session' in sys.modules, 'gtsam' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
    for name in augmap.__all__:
        assert getattr(augmap, name) is not None, name
    assert augmap.Session.__module__ == "augmap.session"
    assert augmap.plan.__module__ == "augmap.nav.astar"
    try:
        augmap.not_a_name  # noqa: B018
    except AttributeError as e:
        assert "not_a_name" in str(e)
    else:
        raise AssertionError("unknown attribute did not raise")
