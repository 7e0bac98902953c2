"""Marker alignment, tracking states, and re-projection of observations on re-alignment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError, StateError
from augmap.geometry import Pose2, pose2_to_pose3, pose3_inverse
from augmap.grid.spec import GridSpec
from augmap.hmd.alignment import AlignmentState, HmdAlignment, marker_alignment, vertical_part
from augmap.hmd.mesh import make_engine, transform_mesh
from augmap.hmd.sensor import HmdMapper, HmdSensorConfig

from .conftest import room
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
