"""The patrol's change monitor: added, removed, moved (one story per object) and people."""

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
    action: str = "occupied"  # the older word, still read

    def history(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "class": self.class_name,
            "first_seen": 0.0,
            "last_seen": 9.0,
            "times_seen": 4,
            "class_probabilities": {self.class_name: 1.0},
        }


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
    # no bag in the map could have moved here: added at once, with a new id
    assert [e["kind"] for e in ev] == ["added"] and ev[0]["class"] == "bag"
    assert abs(ev[0]["x"] - 2.0) < 0.05 and abs(ev[0]["y"] - 3.0) < 0.05
    assert ev[0]["object"] not in (1, 2)
    assert m.observe(1.5, [("bag", bag)], never) == []  # now part of the known objects
    assert m.finish(2.0) == []
    assert m.counts() == {"added": 1}


def test_scattered_false_detections_do_not_cluster() -> None:
    m = monitor()
    rng = np.random.default_rng(0)
    for k in range(20):
        m.observe(0.5 * k, [("bag", rng.uniform(0, 9, 2))], never)
    m.finish(10.0)
    assert m.events == []


def test_removed_only_when_visible_and_not_detected_and_reported_once() -> None:
    m = monitor()
    for k in range(10):  # out of view: never gone
        m.observe(0.5 * k, [], never)
    assert m.events == []
    out = m.observe(5.0, [], always)
    out += m.observe(5.5, [], always)
    # the chair is seen again before its third miss: its count restarts
    out += m.observe(6.0, [("chair", np.array([1.0, 1.0]))], always)
    for k in range(5):
        out += m.observe(6.5 + 0.5 * k, [("chair", np.array([1.0, 1.0]))], always)
    # the table is gone, but it could still turn up elsewhere: nothing is said yet ...
    assert out == []
    # ... until the pairing window has passed
    out += m.observe(6.0 + m.pair_window, [("chair", np.array([1.0, 1.0]))], always)
    assert [(e["kind"], e["class"], e["object"]) for e in out] == [("removed", "table", 2)]
    assert out[0]["history"]["times_seen"] == 4
    for k in range(5):
        out += m.observe(70.0 + k, [], always)
    m.finish(80.0)
    assert m.counts() == {"removed": 2}  # the table once, and the chair once it went too


def test_a_moved_chair_is_one_moved_event_with_its_id_and_history() -> None:
    m = monitor()
    new = np.array([5.0, 2.0])
    kinds = []
    for k in range(6):
        ev = m.observe(0.5 * k, [("chair", new)], lambda xy: bool(np.hypot(*(xy - 1.0)) < 0.1))
        kinds += [e["kind"] for e in ev]
    kinds += [e["kind"] for e in m.finish(10.0)]
    assert kinds == ["moved"]
    (moved,) = m.events
    assert moved["object"] == 1 and moved["class"] == "chair"
    assert (moved["from_x"], moved["from_y"]) == (1.0, 1.0)
    assert (moved["x"], moved["y"]) == (5.0, 2.0)
    assert moved["history"] == {
        "id": 1,
        "class": "chair",
        "first_seen": 0.0,
        "last_seen": 9.0,
        "times_seen": 4,
        "class_probabilities": {"chair": 1.0},
    }


def test_a_new_chair_waits_for_the_old_place_to_be_checked() -> None:
    """The chair shows up elsewhere before the robot looks where it stood: the monitor waits
    (another chair of the map may have moved), and the later miss makes one "moved"."""
    m = monitor()
    new = np.array([5.0, 2.0])
    out = []
    for k in range(4):
        out += m.observe(100.0 + 0.5 * k, [("chair", new)], never)
    assert out == []  # confirmed, but the mapped chair has not been checked lately
    for k in range(4):
        out += m.observe(103.0 + 0.5 * k, [("chair", new)], lambda xy: bool(xy[0] < 1.5))
    assert [e["kind"] for e in out] == ["moved"]


def test_a_new_chair_is_added_when_every_mapped_chair_is_in_place() -> None:
    m = monitor()
    out = []
    for k in range(4):
        out += m.observe(
            0.5 * k, [("chair", np.array([1.0, 1.0])), ("chair", np.array([6.0, 3.0]))], always
        )
    assert [(e["kind"], e["class"]) for e in out] == [("added", "chair")]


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
        {"t": 40.0, "kind": "added", "class": "bag", "x": 4.0, "y": 0.3},  # before the change
        {"t": 70.0, "kind": "removed", "class": "bin", "x": 0.35, "y": 2.6},
    ]
    rep = scripted_reported(changes, objs, events)
    assert [r["reported"] for r in rep] == [True, False, True]
    # a move told as "added" + "removed" is not a reported move
    split = [
        {"t": 35.0, "kind": "added", "class": "chair", "x": 5.1, "y": 2.0},
        {"t": 36.0, "kind": "removed", "class": "chair", "x": 1.0, "y": 1.0},
    ]
    assert not scripted_reported(changes[:1], objs, split)[0]["reported"]


def test_a_gone_object_seen_again_before_its_removal_is_told_is_not_removed() -> None:
    m = monitor()
    for k in range(4):  # four clear views without the table: gone, waiting
        m.observe(0.5 * k, [("chair", np.array([1.0, 1.0]))], always)
    m.observe(3.0, [("chair", np.array([1.0, 1.0])), ("table", np.array([3.0, 1.0]))], always)
    m.finish(100.0)
    assert m.events == []
