"""Marker alignment, tracking states, and re-projection of observations on re-alignment."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError, StateError
from augmap.geometry import Pose2, pose2_to_pose3, pose3_inverse
from augmap.grid.spec import GridSpec
from augmap.hmd.alignment import AlignmentState, HmdAlignment, marker_alignment, vertical_part
from augmap.hmd.mesh import make_engine, transform_mesh
from augmap.hmd.registration import match_to_map, mesh_slice_points
from augmap.hmd.sensor import HmdMapper, HmdSensorConfig, full_projection

from .conftest import box, room
from .test_sensor import head


def rz(yaw: float, t: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = t
    return m


MARKER_ON_ROBOT = rz(math.pi, (-0.1, 0.0, 0.45))  # marker on the robot's back, 0.45 m up


def sighting(t_map_hmd: np.ndarray, robot: Pose2) -> np.ndarray:
    """The marker pose the headset would see, given the true map <- hmd."""
    return pose3_inverse(t_map_hmd) @ pose2_to_pose3(robot) @ MARKER_ON_ROBOT


@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    x=st.floats(-20, 20),
    y=st.floats(-20, 20),
    z=st.floats(-2, 2),
    ryaw=st.floats(-math.pi, math.pi),
    rx=st.floats(-20, 20),
)
def test_marker_alignment_recovers_the_transform(
    yaw: float, x: float, y: float, z: float, ryaw: float, rx: float
) -> None:
    truth = rz(yaw, (x, y, z))
    robot = Pose2(rx, 1.0, ryaw)
    ax, ay, az, ayaw, tilt = marker_alignment(sighting(truth, robot), robot, MARKER_ON_ROBOT)
    assert (ax, ay, az) == pytest.approx((x, y, z), abs=1e-7)
    assert math.cos(ayaw - yaw) == pytest.approx(1.0, abs=1e-9)
    assert tilt == pytest.approx(0.0, abs=1e-6)


def test_vertical_part_drops_a_small_tilt() -> None:
    tilt = np.eye(4)
    a = math.radians(3)
    tilt[:3, :3] = [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
    m = rz(0.7, (1, 2, 3)) @ tilt
    x, y, z, yaw, t = vertical_part(m)
    assert yaw == pytest.approx(0.7, abs=1e-9)
    assert t == pytest.approx(a, abs=1e-9)
    assert (x, y, z) == (1, 2, 3)


def test_states_and_refusal_reasons() -> None:
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT)
    assert al.state is AlignmentState.UNINITIALISED
    with pytest.raises(StateError, match="uninitialised: not aligned yet"):
        al.transform()
    truth = rz(0.3, (1.0, -2.0, 0.0))
    robot = Pose2(2.0, 1.0, 0.5)
    a1 = al.from_marker(sighting(truth, robot), robot, stamp=1.0)
    assert al.state is AlignmentState.TRACKING and a1.epoch == 1 and a1.version == 0
    np.testing.assert_allclose(al.transform(), truth, atol=1e-9)
    al.mark_lost("headset lost tracking")
    assert al.state is AlignmentState.LOST
    with pytest.raises(StateError, match="lost: headset lost tracking; re-align"):
        al.transform()
    # Re-initialised after the loss: a new epoch.
    a2 = al.from_marker(sighting(truth, robot), robot, stamp=2.0)
    assert a2.epoch == 2 and al.tracking
    # A sighting while tracking refines the epoch.
    a3 = al.from_marker(sighting(rz(0.31, (1.01, -2.0, 0.0)), robot), robot)
    assert (a3.epoch, a3.version) == (2, 1)
    # Manual alignment after a loss also starts an epoch.
    al.mark_lost()
    a4 = al.set_manual(0.5, 0.5, 0.1)
    assert a4.epoch == 3 and a4.source == "manual"
    assert sorted(al.epochs) == [1, 2, 3]


def test_tilted_sighting_is_rejected() -> None:
    al = HmdAlignment()
    bad = np.eye(4)
    a = math.radians(40)
    bad[:3, :3] = [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
    with pytest.raises(InputError, match=r"tilted by 40\.0 deg"):
        al.from_marker(bad, Pose2())
    assert al.state is AlignmentState.UNINITIALISED


@pytest.mark.parametrize(
    ("m", "match"),
    [
        (np.eye(3), "4x4"),
        (np.full((4, 4), np.nan), "finite"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "not a rotation"),
    ],
)
def test_bad_marker_poses(m: np.ndarray, match: str) -> None:
    with pytest.raises(InputError, match=match):
        HmdAlignment().from_marker(m, Pose2())


def test_correct_unknown_epoch() -> None:
    with pytest.raises(InputError, match="unknown alignment epoch 7"):
        HmdAlignment().correct_epoch(7, 0, 0, 0)


# -- the mapper -----------------------------------------------------------------------------------
SPEC = GridSpec.covering((-1.0123, -1.0077, 8.0, 6.0), 0.05)
TRUTH = rz(0.25, (0.8, 0.4, 0.0))  # map <- hmd


def _mapper() -> tuple[HmdMapper, HmdAlignment]:
    mesh_hmd = transform_mesh(room(), pose3_inverse(TRUTH))  # the room as the headset sees it
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT)
    mapper = HmdMapper(SPEC, make_engine(mesh_hmd), al, HmdSensorConfig(floor_z=0.0))
    return mapper, al


def _heads_hmd() -> list[np.ndarray]:
    return [pose3_inverse(TRUTH) @ head(1.0, 1.0), pose3_inverse(TRUTH) @ head(4.5, 3.0)]


def test_observations_refused_while_not_tracking() -> None:
    mapper, al = _mapper()
    with pytest.raises(StateError, match="uninitialised"):
        mapper.observe(_heads_hmd()[0])
    al.set_manual(0.8, 0.4, 0.25)
    mapper.observe(_heads_hmd()[0])
    al.mark_lost()
    with pytest.raises(StateError, match="lost"):
        mapper.observe(_heads_hmd()[1])
    assert len(mapper.observations) == 1


def test_realignment_reprojects_instead_of_corrupting() -> None:
    # Reference: the layer built with the true alignment from the start.
    ref, al_ref = _mapper()
    al_ref.set_manual(0.8, 0.4, 0.25)
    for h in _heads_hmd() * 3:
        ref.observe(h)
    # Same sweeps under a wrong alignment (0.3 m, 5 deg off), then a marker refines it.
    mapper, al = _mapper()
    al.set_manual(1.1, 0.4, 0.25 + math.radians(5))
    for h in _heads_hmd() * 3:
        mapper.observe(h)
    wrong = mapper.layer_int8().copy()
    assert (wrong != ref.layer_int8()).sum() > 500
    robot = Pose2(3.0, 2.0, 1.0)
    al.from_marker(sighting(TRUTH, robot), robot)  # tracking: refines epoch 1
    assert mapper.stale()
    win = mapper.sync()
    assert not win.empty
    np.testing.assert_array_equal(mapper.layer_int8(), ref.layer_int8())
    assert not mapper.stale()


def test_old_epochs_keep_their_alignment() -> None:
    mapper, al = _mapper()
    al.set_manual(0.8, 0.4, 0.25)
    mapper.observe(_heads_hmd()[0])
    first = mapper.layer_int8().copy()
    al.mark_lost()
    # After the loss the headset frame moved by 1 m; epoch 2 has its own transform.
    al.set_manual(0.8 + 1.0, 0.4, 0.25)
    assert al.current is not None and al.current.epoch == 2
    moved = rz(0.0, (-1.0, 0.0, 0.0)) @ _heads_hmd()[0]
    mapper.observe(moved)
    assert not mapper.stale()
    # Correcting epoch 1 by hand re-projects only its sweep.
    al.correct_epoch(1, 0.8, 0.4, 0.25)
    assert mapper.stale()
    mapper.sync()
    assert mapper.layer_int8().shape == first.shape
    assert [o.epoch for o in mapper.observations] == [1, 2]


def test_a_mapper_without_a_mesh_refuses_sweeps_until_given_one() -> None:
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT)
    al.set_manual(0.8, 0.4, 0.25)
    mapper = HmdMapper(SPEC, None, al, HmdSensorConfig(floor_z=0.0))
    with pytest.raises(StateError, match="no headset mesh"):
        mapper.observe(_heads_hmd()[0])
    mapper.set_engine(make_engine(transform_mesh(room(), pose3_inverse(TRUTH))))
    assert not mapper.observe(_heads_hmd()[0]).empty


def test_a_superseding_mesh_is_used_when_sweeps_are_replayed() -> None:
    # First sweeps into a mesh without the table; the grown mesh (with it) supersedes it, so a
    # re-alignment replays every sweep into the grown mesh and the table appears.
    bare = transform_mesh(room(table=False), pose3_inverse(TRUTH))
    full = transform_mesh(room(), pose3_inverse(TRUTH))
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT)
    al.set_manual(0.8, 0.4, 0.25 + 0.01)
    mapper = HmdMapper(SPEC, make_engine(bare), al, HmdSensorConfig(floor_z=0.0))
    for h in _heads_hmd():
        mapper.observe(h)
    mapper.set_engine(make_engine(full), supersede=True)
    assert len(mapper.engines) == 1
    assert {o.engine for o in mapper.observations} == {0}
    al.set_manual(0.8, 0.4, 0.25)  # tracking: refines epoch 1
    mapper.sync()
    ref, al_ref = _mapper()
    al_ref.set_manual(0.8, 0.4, 0.25)
    for h in _heads_hmd():
        ref.observe(h)
    np.testing.assert_array_equal(mapper.layer_int8(), ref.layer_int8())


# -- the filter over sightings ----------------------------------------------------------------
def noisy_sighting(
    truth: np.ndarray, robot: Pose2, rng: np.random.Generator, sigma: tuple[float, float]
) -> np.ndarray:
    """A sighting whose marker pose has planar noise (sigma m, sigma rad) in the marker frame."""
    nx, ny = rng.normal(0.0, sigma[0], 2)
    return sighting(truth, robot) @ rz(float(rng.normal(0.0, sigma[1])), (nx, ny, 0.0))


def _robot_poses(rng: np.random.Generator, n: int) -> list[Pose2]:
    return [
        Pose2(float(rng.uniform(-8, 8)), float(rng.uniform(-6, 6)), float(rng.uniform(-3, 3)))
        for _ in range(n)
    ]


def test_fused_sightings_shrink_the_yaw_error_as_their_covariance_says() -> None:
    # 60 trials of 20 sightings each, robot poses spread over a 16 x 12 m area, marker noise
    # 1 cm / 0.5 deg (the filter's model), robot poses exact.
    sigma = (0.01, math.radians(0.5))
    truth = rz(0.4, (3.0, -2.0, 0.1))
    rng = np.random.default_rng(7)
    first, fused, claimed = [], [], []
    for _ in range(60):
        al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT, robot_sigma=(1e-4, 1e-5), drift=(0, 0))
        for k, robot in enumerate(_robot_poses(rng, 20)):
            a = al.from_marker(noisy_sighting(truth, robot, rng, sigma), robot, stamp=float(k))
            if k == 0:
                first.append(abs(a.yaw - 0.4))
        est = al.estimate()
        assert est is not None
        fused.append(est[2] - 0.4)
        claimed.append(math.sqrt(est[3][2, 2]))
    rms = math.sqrt(float(np.mean(np.square(fused))))
    # the fused yaw is about sqrt(20) times better than one sighting (0.5 deg)...
    assert rms < math.radians(0.5) / math.sqrt(20) * 1.4
    assert float(np.mean(first)) > 3 * float(np.mean(np.abs(fused)))
    # ... and the filter's own sigma says so (a consistent covariance, within 30 %)
    assert 0.7 < rms / float(np.mean(claimed)) < 1.3
    # so 1.2 deg of misalignment (a 2.4-sigma single sighting) cannot survive 20 sightings
    assert max(abs(f) for f in fused) < math.radians(0.45)


def test_a_sighting_far_from_the_estimate_is_rejected_and_changes_nothing() -> None:
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT)
    robot = Pose2(2.0, 1.0, 0.3)
    for k in range(5):
        al.from_marker(sighting(TRUTH, robot), robot, stamp=float(k))
    before = al.estimate()
    bad = sighting(rz(0.25 + math.radians(8), (0.8, 0.4, 0.0)), robot)
    with pytest.raises(InputError, match=r"rejected.*Mahalanobis"):
        al.from_marker(bad, robot, stamp=6.0)
    after = al.estimate()
    assert before is not None and after is not None
    assert after[:3] == before[:3]
    assert al.rejected == 1


def test_three_agreeing_rejected_sightings_mean_the_headset_frame_jumped() -> None:
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT)
    robots = [Pose2(2.0, 1.0, 0.3), Pose2(-1.0, 3.0, 2.0), Pose2(4.0, -2.0, -1.0)]
    for k, r in enumerate(robots):
        al.from_marker(sighting(TRUTH, r), r, stamp=float(k))
    assert al.current is not None and al.current.epoch == 1
    jumped = rz(0.25 + 0.5, (2.8, 0.4, 0.0))  # the headset relocalised 2 m and 29 deg away
    for k, r in enumerate(robots[:2]):
        with pytest.raises(InputError, match="rejected"):
            al.from_marker(sighting(jumped, r), r, stamp=10.0 + k)
    a = al.from_marker(sighting(jumped, robots[2]), robots[2], stamp=12.0)
    assert a.epoch == 2
    assert a.yaw == pytest.approx(0.75, abs=1e-6)
    assert al.epochs[1].yaw == pytest.approx(0.25, abs=1e-6)
    assert "jumped" in al.reason


def test_sub_cell_refinements_do_not_republish_the_alignment() -> None:
    # each sighting moves the estimate a little; the layer is re-projected only when the
    # change exceeds publish_tolerance at the lever arm (2.5 cm at 10 m by default)
    rng = np.random.default_rng(3)
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT, drift=(0.0, 0.0))
    versions = []
    for k, robot in enumerate(_robot_poses(rng, 40)):
        al.from_marker(noisy_sighting(TRUTH, robot, rng, (0.01, math.radians(0.5))), robot, k)
        assert al.current is not None
        versions.append(al.current.version)
    assert versions[-1] < 15  # most of the 40 sightings changed the estimate by less
    assert versions[-1] == versions[-10]  # and late ones hardly ever
    est = al.estimate()
    assert est is not None and al.current is not None
    moved = math.hypot(est[0] - al.current.x, est[1] - al.current.y)
    assert moved + 10.0 * abs(est[2] - al.current.yaw) <= 0.025


# -- registration against the robot map -------------------------------------------------------
def furnished() -> trimesh.Trimesh:
    """The conftest room with a cabinet, a crate and a column (things a LiDAR at 0.2 m sees)."""
    return trimesh.util.concatenate(
        [
            room(),
            box((0.2, 3.3, 0.0), (1.6, 3.9, 1.8)),
            box((4.6, 0.4, 0.0), (5.2, 1.0, 0.7)),
            box((3.9, 2.9, 0.0), (4.1, 3.1, 2.5)),
        ]
    )


def robot_map(mesh_map: trimesh.Trimesh, spec: GridSpec) -> np.ndarray:
    """What a robot's LiDAR maps of a room: the cells its beams end in (the surfaces at its
    scan heights), free floor elsewhere inside, unknown outside."""
    data = full_projection(mesh_map, spec, 0.1, 0.4, floor_z=0.0)
    out = np.where(data == -1, -1, 0).astype(np.int8)
    cells = spec.world_to_cell(mesh_slice_points(mesh_map, (0.1, 0.4), 0.0))
    cells = cells[spec.contains(cells)]
    out[cells[:, 1], cells[:, 0]] = 100
    return out


@settings(max_examples=25)
@given(
    st.floats(-1.5, 1.5), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-math.pi, math.pi)
)
def test_matching_the_mesh_to_the_robot_map_removes_an_injected_misalignment(
    dyaw_deg: float, dx: float, dy: float, truth_yaw: float
) -> None:
    truth = rz(truth_yaw, (0.8, 0.4, 0.0))
    mesh_hmd = transform_mesh(furnished(), pose3_inverse(truth))
    spec = GridSpec.covering((-1.0123, -1.0077, 7.0, 5.0), 0.05)
    grid = robot_map(furnished(), spec)
    pts = mesh_slice_points(mesh_hmd, (0.1, 0.4), 0.0)
    prior = (0.8 + dx, 0.4 + dy, truth_yaw + math.radians(dyaw_deg))
    cov = np.diag([0.1**2, 0.1**2, math.radians(0.6) ** 2])  # one sighting's
    m = match_to_map(pts, grid, spec, prior, cov)
    assert m.accepted, m.reason
    # The room's faces lie on the 5 cm lattice, all at one place inside their map cells: a
    # shared offset of up to half a cell per axis is what the map can tell, and over the
    # room's 3 m reach that is 0.3 deg of yaw. The match claims as much and does as well.
    sig_xy = math.sqrt(max(np.linalg.eigvalsh(m.cov[:2, :2])))
    sig_yaw = math.sqrt(m.cov[2, 2])
    assert sig_yaw < math.radians(0.3) and sig_xy < 0.02
    assert abs(Pose2(0, 0, m.yaw - truth_yaw).yaw) < 2 * sig_yaw
    assert math.hypot(m.x - 0.8, m.y - 0.4) < 2.5 * sig_xy


def test_a_match_along_a_featureless_corridor_is_refused() -> None:
    # two long parallel walls: the slice fixes the yaw and the sideways offset, not the offset
    # along the corridor
    walls = trimesh.util.concatenate(
        [box((-1.0, 0.0, 0.0), (7.0, 0.1, 2.5)), box((-1.0, 2.0, 0.0), (7.0, 2.1, 2.5))]
    )
    spec = GridSpec.covering((-1.5123, -0.5077, 7.5, 2.6), 0.05)
    grid = robot_map(walls, spec)
    pts = mesh_slice_points(walls, (0.1, 0.4), 0.0)
    pts = pts[(pts[:, 0] > 1.0) & (pts[:, 0] < 5.0)]  # the headset saw a part of it
    m = match_to_map(pts, grid, spec, (0.1, 0.0, 0.0), np.diag([0.1**2, 0.1**2, 1e-4]))
    assert not m.accepted
    assert "constrained" in m.reason or "second" in m.reason


def test_the_mapper_fuses_a_verified_map_match_into_the_alignment() -> None:
    truth = rz(0.25, (0.8, 0.4, 0.0))
    mesh_hmd = transform_mesh(furnished(), pose3_inverse(truth))
    al = HmdAlignment(marker_on_robot=MARKER_ON_ROBOT)
    spec = GridSpec.covering((-1.0123, -1.0077, 7.0, 5.0), 0.05)
    mapper = HmdMapper(spec, make_engine(mesh_hmd), al, HmdSensorConfig(floor_z=0.0))
    robot = Pose2(5.0, 2.0, 0.3)  # one sighting, 1.2 deg off (a 2.4-sigma marker pose)
    seen = sighting(truth, robot) @ rz(math.radians(1.2), (0.0, 0.0, 0.0))
    al.from_marker(seen, robot, stamp=0.0)
    assert abs(al.transform()[1, 0] - math.sin(0.25)) > 0.01
    mapper.observe(pose3_inverse(truth) @ head(2.0, 2.0))
    m = mapper.register_to_map(robot_map(furnished(), spec), stamp=1.0)
    assert m.accepted, m.reason
    est = al.estimate()
    assert est is not None
    assert abs(est[2] - 0.25) < math.radians(0.4)  # from 1.2 deg
    assert al.current is not None and "map" in al.current.source
    assert mapper.stale()  # the layer will be re-projected with it
