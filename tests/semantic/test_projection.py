"""Pixel-to-map projection: exact pinhole and the paper's pixel-to-angle model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.geometry import Pose2, pose3_inverse
from augmap.semantic.camera import Intrinsics
from augmap.semantic.projection import (
    camera_mount,
    map_from_camera,
    model_error_profile,
    project,
    project_angle_model,
    project_pinhole,
)

K = Intrinsics(585.0, 585.0, 319.5, 239.5, 640, 480)
SMALL = Intrinsics(140.0, 140.0, 79.5, 59.5, 160, 120)


def test_camera_mount_axes_follow_rep103() -> None:
    m = camera_mount(0.1, 0.0, 1.0)
    r = m[:3, :3]
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)  # optical z = robot forward
    np.testing.assert_allclose(r[:, 0], [0, -1, 0], atol=1e-12)  # optical x = robot right
    np.testing.assert_allclose(r[:, 1], [0, 0, -1], atol=1e-12)  # optical y = down
    down = camera_mount(pitch=0.3)[:3, 2]
    assert down[2] == pytest.approx(-math.sin(0.3))  # positive pitch looks down


def test_pinhole_on_a_wall_in_front() -> None:
    """Level camera 1 m high at (1, 2) facing +y; a wall 3 m ahead: all points at y = 5."""
    d = np.full(SMALL.shape, 3.0, dtype=np.float32)
    pose = Pose2(1.0, 2.0, math.pi / 2)
    pts = project_pinhole(d, SMALL, pose, camera_mount(z=1.0))
    assert len(pts) == d.size
    np.testing.assert_allclose(pts.xy[:, 1], 5.0, atol=1e-9)
    v, u = np.divmod(pts.pixel, SMALL.width)
    # the robot faces +y, so image right (+u) is map +x
    np.testing.assert_allclose(pts.xy[:, 0], 1.0 + (u - SMALL.cx) / SMALL.fx * 3.0, atol=1e-9)
    np.testing.assert_allclose(pts.z, 1.0 - (v - SMALL.cy) / SMALL.fy * 3.0, atol=1e-9)
    np.testing.assert_allclose(pts.origin, [1.0, 2.0, 1.0])


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.floats(-math.pi, math.pi),
    st.floats(-0.6, 0.6),
    st.floats(0.2, 1.5),
    st.integers(0, 10_000),
)
def test_pinhole_points_reproject_to_their_pixels(
    x: float, y: float, yaw: float, pitch: float, h: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.3, 6.0, SMALL.shape).astype(np.float32)
    d[rng.random(SMALL.shape) < 0.3] = 0.0
    mount = camera_mount(0.1, -0.05, h, pitch=pitch, yaw=0.1)
    pts = project_pinhole(d, SMALL, Pose2(x, y, yaw), mount)
    assert len(pts) == np.count_nonzero(d)
    cam = pose3_inverse(map_from_camera(Pose2(x, y, yaw), mount))
    q = np.column_stack([pts.xy, pts.z]) @ cam[:3, :3].T + cam[:3, 3]
    v, u = np.divmod(pts.pixel, SMALL.width)
    np.testing.assert_allclose(SMALL.fx * q[:, 0] / q[:, 2] + SMALL.cx, u, atol=1e-6)
    np.testing.assert_allclose(SMALL.fy * q[:, 1] / q[:, 2] + SMALL.cy, v, atol=1e-6)
    np.testing.assert_allclose(q[:, 2], d[v, u], rtol=1e-6)


def test_angle_model_is_the_papers_polar_placement() -> None:
    """Level camera: R = D cos(phi), theta = (u - u_c) A_X, point = pose (+) polar(R, theta)."""
    rng = np.random.default_rng(3)
    d = rng.uniform(0.5, 5.0, SMALL.shape).astype(np.float32)
    pose = Pose2(2.0, -1.0, 0.7)
    pts = project_angle_model(d, SMALL, pose, camera_mount(z=0.9))
    v, u = np.divmod(pts.pixel, SMALL.width)
    ax = SMALL.hfov / SMALL.width
    ay = SMALL.vfov / SMALL.height
    theta = (u - SMALL.cx) * ax
    phi = (v - SMALL.cy) * ay
    dd = d[v, u].astype(np.float64)
    r = dd * np.cos(phi)
    # polar around the robot: right of the image centre is negative robot y
    local = np.column_stack([r * np.cos(theta), -r * np.sin(theta)])
    np.testing.assert_allclose(pts.xy, pose.apply(local), atol=1e-9)
    np.testing.assert_allclose(pts.z, 0.9 - dd * np.sin(phi), atol=1e-9)


def test_models_agree_at_the_principal_point_and_diverge_towards_the_edges() -> None:
    d = np.full(K.shape, 3.0, dtype=np.float32)
    prof = model_error_profile(d, K, camera_mount(z=1.0), bins=5)
    means = [b["mean_m"] for b in prof]
    assert means == sorted(means)  # grows monotonically with the distance from the centre
    assert means[0] < 0.03
    assert means[-1] > 10 * means[0]
    # at (almost exactly) the principal point both models give the same point
    centre = np.zeros(K.shape, np.float32)
    centre[240, 320] = 2.0
    a = project_pinhole(centre, K, Pose2(), camera_mount(z=1.0))
    b = project_angle_model(centre, K, Pose2(), camera_mount(z=1.0))
    assert np.hypot(*(a.xy - b.xy)[0]) < 2e-3


def test_band_mask_stride_and_range() -> None:
    d = np.full(SMALL.shape, 3.0, dtype=np.float32)
    mount = camera_mount(z=1.0)
    pts = project_pinhole(d, SMALL, Pose2(), mount, band=(0.5, 1.2))
    assert len(pts) > 0 and np.all((pts.z >= 0.5) & (pts.z <= 1.2))
    full = project_pinhole(d, SMALL, Pose2(), mount)
    np.testing.assert_array_equal(full.in_band((0.5, 1.2)).pixel, pts.pixel)
    mask = np.zeros(SMALL.shape, bool)
    mask[10:20, 30:35] = True
    assert len(project_pinhole(d, SMALL, Pose2(), mount, mask=mask)) == 50
    assert len(project_pinhole(d, SMALL, Pose2(), mount, stride=4)) == 40 * 30
    assert len(project_pinhole(d, SMALL, Pose2(), mount, max_range=2.5)) == 0


def test_4x4_pose_without_mount_is_map_from_camera() -> None:
    d = np.full(SMALL.shape, 2.0, dtype=np.float32)
    t = map_from_camera(Pose2(1, 1, 0.3), camera_mount(z=1.0))
    a = project(d, SMALL, t)
    b = project(d, SMALL, Pose2(1, 1, 0.3), camera_mount(z=1.0))
    np.testing.assert_allclose(a.xy, b.xy)


def test_projection_errors() -> None:
    d = np.full(SMALL.shape, 2.0, dtype=np.float32)
    with pytest.raises(InputError, match="mount"):
        project(d, SMALL, Pose2())
    with pytest.raises(InputError, match="model"):
        project(d, SMALL, Pose2(), camera_mount(), model="fisheye")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="shape"):
        project(d[:10], SMALL, Pose2(), camera_mount())
    with pytest.raises(InputError, match="4x4"):
        project(d, SMALL, Pose2(), np.eye(3))
    with pytest.raises(InputError, match="band"):
        project(d, SMALL, Pose2(), camera_mount(), band=(1.0, 0.0))
    with pytest.raises(InputError, match="stride"):
        project(d, SMALL, Pose2(), camera_mount(), stride=0)
    with pytest.raises(InputError, match="mask shape"):
        project(d, SMALL, Pose2(), camera_mount(), mask=np.ones((3, 3), bool))
