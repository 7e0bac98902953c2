"""The patrol's change monitor: appeared, missing, moved and people, against a semantic map."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from shapely.geometry import box

from augmap.geometry import Pose2
from augmap.sim.events import ChangeMonitor, scripted_reported
from augmap.sim.world import Change, WorldObject


@dataclass
class _Obj:
    id: int
    class_name: str
    centroid: tuple[float, float]
    polygon: Any
    action: str = "occupied"


def monitor() -> ChangeMonitor:
    m = ChangeMonitor(confirm=3, confirm_time=1.0, miss_frames=3)
    m.set_map(
        [
            _Obj(1, "chair", (1.0, 1.0), box(0.8, 0.8, 1.2, 1.2)),
            _Obj(2, "table", (3.0, 1.0), box(2.4, 0.7, 3.6, 1.3)),
        ]
    )
    return m


def always(_: np.ndarray) -> bool:
    return True


def never(_: np.ndarray) -> bool:
    return False


def test_known_objects_are_confirmed_not_reported() -> None:
    m = monitor()
    for k in range(10):
        assert (
            m.observe(
                0.5 * k,
                [("chair", np.array([1.05, 0.95])), ("table", np.array([2.5, 1.2]))],
                always,
            )
            == []
        )
    assert m.events == []


def test_a_new_object_is_reported_once_after_confirmation() -> None:
    m = monitor()
    bag = np.array([2.0, 3.0])
    assert m.observe(0.0, [("bag", bag)], never) == []
    assert m.observe(0.5, [("bag", bag + 0.05)], never) == []
    ev = m.observe(1.0, [("bag", bag - 0.05)], never)
    assert [e["kind"] for e in ev] == ["appeared"] and ev[0]["class"] == "bag"
    assert abs(ev[0]["x"] - 2.0) < 0.05 and abs(ev[0]["y"] - 3.0) < 0.05
    assert m.observe(1.5, [("bag", bag)], never) == []  # now part of the known objects
    assert m.counts() == {"appeared": 1}


def test_scattered_false_detections_do_not_cluster() -> None:
    m = monitor()
    rng = np.random.default_rng(0)
    for k in range(20):
        m.observe(0.5 * k, [("bag", rng.uniform(0, 9, 2))], never)
    assert m.events == []


def test_missing_only_when_visible_and_not_detected() -> None:
    m = monitor()
    for k in range(10):  # out of view: never missing
        m.observe(0.5 * k, [], never)
    assert m.events == []
    out = m.observe(5.0, [], always)
    out += m.observe(5.5, [], always)
    # the chair is seen again before its third miss: its count restarts
    out += m.observe(6.0, [("chair", np.array([1.0, 1.0]))], always)
    assert [(e["kind"], e["class"]) for e in out] == [("missing", "table")]
    for k in range(5):
        out += m.observe(6.5 + 0.5 * k, [("chair", np.array([1.0, 1.0]))], always)
    assert [(e["kind"], e["class"]) for e in out] == [("missing", "table")]


def test_missing_and_appeared_of_one_class_pair_into_moved() -> None:
    m = monitor()
    new = np.array([5.0, 2.0])
    kinds = []
    for k in range(6):
        ev = m.observe(0.5 * k, [("chair", new)], lambda xy: bool(np.hypot(*(xy - 1.0)) < 0.1))
        kinds += [e["kind"] for e in ev]
    assert kinds.count("missing") == 1 and kinds.count("appeared") == 1
    assert kinds[-1] == "moved"
    moved = next(e for e in m.events if e["kind"] == "moved")
    assert (moved["from_x"], moved["from_y"]) == (1.0, 1.0)
    assert (moved["x"], moved["y"]) == (5.0, 2.0)


def test_people_reported_once_per_track() -> None:
    m = monitor()
    assert m.person(1.0, 7, np.array([1.0, 2.0]))["kind"] == "person"
    assert m.person(1.1, 7, np.array([1.1, 2.0])) is None
    assert m.person(1.2, 8, np.array([4.0, 2.0])) is not None
    assert m.counts() == {"person": 2}


def test_scripted_changes_matched_by_kind_class_and_place() -> None:
    chair = WorldObject("chair_2", "chair", "chair", Pose2(1.0, 1.0, 0.0), (0.45, 0.45, 0.9))
    bin_ = WorldObject("bin_1", "bin", "cylinder", Pose2(0.3, 2.6, 0.0), (0.3, 0.3, 0.5))
    bag = WorldObject("bag_1", "bag", "box", Pose2(4.0, 0.25, 0.0), (0.3, 0.2, 0.4))
    changes = [
        Change(30.0, "move", "chair_2", pose=Pose2(5.0, 2.0, 0.0)),
        Change(45.0, "add", "bag_1", obj=bag),
        Change(60.0, "remove", "bin_1"),
    ]
    objs = {"chair_2": chair, "bin_1": bin_}
    events = [
        {
            "t": 35.0,
            "kind": "moved",
            "class": "chair",
            "x": 5.1,
            "y": 2.0,
            "from_x": 1.0,
            "from_y": 1.0,
        },
        {"t": 40.0, "kind": "appeared", "class": "bag", "x": 4.0, "y": 0.3},  # before the change
        {"t": 70.0, "kind": "missing", "class": "bin", "x": 0.35, "y": 2.6},
    ]
    rep = scripted_reported(changes, objs, events)
    assert [r["reported"] for r in rep] == [True, False, True]
