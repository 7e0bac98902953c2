"""Sensor geometry against the built-in classroom: walls at the right range, what each sees."""

from __future__ import annotations

import math

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.sim.scenarios import classroom
from augmap.sim.sensors import (
    CameraConfig,
    Crowd,
    HmdMeshConfig,
    Labels,
    Lidar2D,
    LidarConfig,
    RgbdCamera,
    Scene,
    SpatialMeshSensor,
    head_pose,
)
from augmap.sim.world import World


@pytest.fixture(scope="module")
def world() -> World:
    return classroom()


@pytest.fixture(scope="module")
def scene(world: World) -> Scene:
    return Scene.build(world)


def beam(scan_angles: np.ndarray, angle: float) -> int:
    return int(np.argmin(np.abs(np.angle(np.exp(1j * (scan_angles - angle))))))


def test_lidar_meets_walls_at_the_right_range(scene: Scene) -> None:
    lidar = Lidar2D(LidarConfig(angle_increment_deg=0.5))
    assert lidar.config.beams == 720
    pose = Pose2(0.8, 0.8, 0.3)
    scan = lidar.scan(scene, pose)
    a = lidar.config.angles()
    # south wall (y = 0) straight to the robot's right, west wall (x = 0) behind-left
    south = scan.ranges[beam(a, -math.pi / 2 - 0.3)]
    west = scan.ranges[beam(a, math.pi - 0.3)]
    assert south == pytest.approx(0.8, abs=1e-4)
    assert west == pytest.approx(0.8, abs=1e-4)
    # an oblique beam at 45 degrees left of the south-west diagonal
    ang = -3 * math.pi / 4 + 0.1
    r = scan.ranges[beam(a, ang - 0.3)]
    exp = min(0.8 / abs(math.sin(ang)), 0.8 / abs(math.cos(ang)))
    assert r == pytest.approx(exp, abs=0.02)


def test_lidar_noise_and_dropouts(scene: Scene) -> None:
    lidar = Lidar2D(LidarConfig(dropout=0.05))
    clean = lidar.scan(scene, Pose2(4.5, 0.9, 0.0))
    noisy = lidar.scan(scene, Pose2(4.5, 0.9, 0.0), rng=np.random.default_rng(1))
    drop = np.isnan(noisy.ranges)
    assert 5 <= drop.sum() <= 40
    ok = np.isfinite(noisy.ranges) & np.isfinite(clean.ranges)
    err = noisy.ranges[ok] - clean.ranges[ok]
    assert 0.003 < float(np.std(err)) < 0.03
    assert abs(float(np.mean(err))) < 0.005


def test_table_top_invisible_to_lidar_but_its_legs_are_seen(world: World, scene: Scene) -> None:
    lidar = Lidar2D()
    # the robot faces table_1 (top spans x 1.6..2.8, y 1.8..2.4); the beam through the table's
    # middle passes between the legs and goes on to the far wall
    pose = Pose2(2.2, 0.9, math.pi / 2)
    scan = lidar.scan(scene, pose)
    labels = scene.labels
    a = lidar.config.angles()
    ahead = beam(a, 0.0)
    assert scan.ranges[ahead] > 1.8
    assert labels.instance_names[scan.instance[ahead]] != "table_1"
    seen = {labels.instance_names[i] for i in np.unique(scan.instance) if i}
    assert "table_1" in seen  # the legs
    pts = scan.points()
    on_t1 = (pts[:, 0] > 1.55) & (pts[:, 0] < 2.85) & (pts[:, 1] > 1.75) & (pts[:, 1] < 2.45)
    # every LiDAR point on table_1 lies on a leg (within the leg's section of a corner)
    corners = np.array([[1.645, 1.845], [2.755, 1.845], [1.645, 2.355], [2.755, 2.355]])
    near_leg = np.min(np.linalg.norm(pts[on_t1, None, :] - corners[None], axis=2), axis=1)
    assert on_t1.sum() > 0 and near_leg.max() < 0.06


def test_glass_invisible_to_lidar_and_depth(world: World, scene: Scene) -> None:
    # face the glass partition (x = 6.6, y 3.6..5.5) from the west at y = 4.5
    lidar = Lidar2D()
    scan = lidar.scan(scene, Pose2(5.5, 4.5, 0.0))
    r = scan.ranges[beam(lidar.config.angles(), 0.0)]
    assert r == pytest.approx(9.0 - 5.5, abs=1e-3)  # the east wall behind the glass
    glass_scene = Scene.build(world, glass=True)
    assert glass_scene.cast(np.array([[5.5, 4.5, 0.2]]), np.array([[1.0, 0, 0]]))[0][0] == (
        pytest.approx(6.59 - 5.5, abs=1e-3)
    )
    cam = RgbdCamera(CameraConfig(pitch_deg=0.0))
    frame = cam.capture(scene, Pose2(5.4, 4.5, 0.0))
    glass_id = scene.labels.instance("glass_1")
    assert not (frame.instance == glass_id).any()
    centre = frame.depth[240, 320]
    assert centre == pytest.approx(9.0 - 5.4 - 0.1, abs=0.01)  # camera mount 0.1 m ahead


def test_camera_depth_is_z_depth_with_growing_noise(scene: Scene) -> None:
    cfg = CameraConfig(pitch_deg=0.0)
    assert cfg.fx == pytest.approx(320 / math.tan(math.radians(35)))
    assert cfg.fy == pytest.approx(240 / math.tan(math.radians(21.5)))
    cam = RgbdCamera(cfg)
    # looking at the west wall from x = 2.0 (optical centre 0.1 behind the robot's nose)
    robot = Pose2(2.1, 2.9, math.pi)
    clean = cam.capture(scene, robot)
    wall_px = clean.instance == scene.labels.instance("wall")
    assert wall_px[200:280, 300:340].all()
    assert np.nanmax(np.abs(clean.depth[200:280, 300:340] - 2.0)) < 1e-3  # flat wall: same z
    near = cam.capture(scene, Pose2(0.9, 2.9, math.pi), rng=np.random.default_rng(0))
    far = cam.capture(scene, Pose2(4.1, 2.9, math.pi), rng=np.random.default_rng(0))
    n = near.depth[230:250, 310:330] - 0.8
    f = far.depth[230:250, 310:330] - 4.0
    assert np.nanstd(f) > 5 * np.nanstd(n)
    assert clean.depth.shape == (480, 640) and clean.rgb.shape == (480, 640, 3)


def test_instance_and_class_images_agree(world: World, scene: Scene) -> None:
    cam = RgbdCamera()
    frame = cam.capture(scene, Pose2(0.8, 0.8, 0.5))
    labels = scene.labels
    cid = labels.instance_class[frame.instance]
    assert (cid == frame.label).all()
    seen = {labels.instance_names[i] for i in np.unique(frame.instance)}
    assert {"table_1", "chair_1", "floor", "wall"} <= seen
    # back-projected table pixels land on the table's top or legs
    K, T = frame.K, frame.T_map_camera
    v, u = np.nonzero(frame.instance == labels.instance("table_1"))
    z = frame.depth[v, u].astype(np.float64)
    pts_cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pts = pts_cam @ T[:3, :3].T + T[:3, 3]
    assert (pts[:, 0] > 1.59).all() and (pts[:, 0] < 2.81).all()
    assert (pts[:, 1] > 1.79).all() and (pts[:, 1] < 2.41).all()
    assert pts[:, 2].max() == pytest.approx(0.75, abs=2e-3)


def test_people_are_seen_by_lidar_and_camera(world: World, scene: Scene) -> None:
    labels = Labels.of_world(world)
    crowd = Crowd(
        np.array([[3.0, 0.8]]),
        np.array([0.2]),
        np.array([1.7]),
        np.array([labels.instance("student_1")], dtype=np.int32),
        np.zeros((1, 2)),
    )
    lidar = Lidar2D()
    scan = lidar.scan(scene, Pose2(1.0, 0.8, 0.0), crowd)
    ahead = beam(lidar.config.angles(), 0.0)
    assert scan.ranges[ahead] == pytest.approx(1.8, abs=1e-3)
    assert scan.instance[ahead] == labels.instance("student_1")
    frame = RgbdCamera().capture(scene, Pose2(1.0, 0.8, 0.0), crowd)
    person = frame.instance == labels.instance("student_1")
    assert person.sum() > 1000
    assert labels.classes[int(np.median(frame.label[person]))] == "person"


def test_hmd_mesh_grows_and_holds_the_table_top(world: World) -> None:
    sensor = SpatialMeshSensor(world, HmdMeshConfig())
    assert sensor.seen_faces == 0
    # the wearer stands south of table_1 and looks down at it
    n1 = sensor.observe(head_pose(2.2, 1.0, math.pi / 2, pitch=math.radians(40)))
    assert n1 > 0
    mesh = sensor.mesh()
    inst = sensor.face_instance()
    t1 = mesh.triangles[inst == sensor.scene.labels.instance("table_1")]
    assert len(t1) > 0
    top = t1[np.all(np.abs(t1[:, :, 2] - 0.75) < 0.02, axis=1)]
    assert len(top) > 10  # the top surface, which the LiDAR never sees
    assert not (inst == sensor.scene.labels.instance("glass_1")).any()
    # looking again from the same place adds nothing; turning around adds the wall behind
    assert sensor.observe(head_pose(2.2, 1.0, math.pi / 2, pitch=math.radians(40))) == 0
    v = sensor.version
    assert sensor.observe(head_pose(2.2, 1.0, -math.pi / 2, pitch=0.0)) > 0
    assert sensor.version == v + 1
    assert sensor.seen_faces > n1
