"""Session: incremental state equals full recomputation, events, persistence, durability."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from augmap.edits.ops import Action, CircleEdit, LineEdit, RectangleEdit
from augmap.errors import InputError, StateError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec, Window
from augmap.merge.costmap import CostmapParams, build_costmap
from augmap.merge.policy import Layers, Source, merge_layers
from augmap.session import ChangeEvent, ObjectFootprint, Session

SPEC = GridSpec(0.05, 120, 90, (-1.0, -1.0, 0.0))
PARAMS = CostmapParams(robot_radius=0.1, inflation_radius=0.3)
KW = {"costmap": PARAMS}


def robot_map(spec: GridSpec = SPEC) -> np.ndarray:
    m = np.zeros(spec.shape, dtype=np.int8)
    m[:, :3] = 100
    m[40, 10:90] = 100
    m[80:, :] = -1
    return m


def square(x: float, y: float, s: float, action: str = "occupy") -> dict[str, object]:
    return {
        "op": "polygon",
        "action": action,
        "points": [[x, y], [x + s, y], [x + s, y + s], [x, y + s]],
    }


def test_layers_merge_and_costmap_agree_with_pure_functions() -> None:
    s = Session(SPEC, **KW)
    s.set_robot_map(robot_map())
    hmd = np.full(SPEC.shape, -1, np.int8)
    hmd[10:20, 50:60] = 100
    s.set_hmd_layer(hmd)
    s.apply_edits([square(0.5, 0.5, 0.5), square(2.0, 2.0, 0.4, "keepout")], author="ann")
    s.set_objects([ObjectFootprint("t1", "table", ((3.0, 0.0), (3.5, 0.0), (3.5, 0.5)), "occupy")])
    s.check_consistency()
    np.testing.assert_array_equal(s.layer("hmd"), hmd)  # int8 round trip is exact
    aug, prov = merge_layers(
        Layers(
            s.layer("robot"), s.layer("hmd"), s.edit_codes(), s.layer("objects"), s.layer("dynamic")
        )
    )
    np.testing.assert_array_equal(s.layer("augmented"), aug)
    np.testing.assert_array_equal(s.provenance(), prov)
    keep = s.keepout_mask() == 100
    assert keep.sum() > 0
    np.testing.assert_array_equal(s.costmap(), build_costmap(aug, SPEC, PARAMS, keep))
    assert (prov == Source.HMD).sum() == 100 and (prov == Source.HUMAN).any()
    assert (prov == Source.OBJECTS).any()


ops_st = st.lists(
    st.one_of(
        st.tuples(
            st.just("edit"),
            st.floats(-1.5, 5.0),
            st.floats(-1.5, 3.5),
            st.floats(0.05, 1.5),
            st.sampled_from([a.value for a in Action]),
        ),
        st.tuples(st.just("undo"), st.sampled_from([None, "ann", "bob"])),
        st.tuples(st.just("redo"), st.sampled_from([None, "ann", "bob"])),
        st.tuples(st.just("hmd"), st.floats(-1.0, 4.0), st.floats(-1.0, 3.0)),
        st.tuples(st.just("dyn"), st.integers(0, 119), st.integers(0, 89)),
        st.tuples(
            st.just("obj"),
            st.floats(-1.0, 4.0),
            st.floats(-1.0, 3.0),
            st.sampled_from(["occupy", "free", "keepout", "ignore"]),
        ),
    ),
    min_size=1,
    max_size=10,
)


@given(ops_st, st.sampled_from(["default", "human>hmd>robot", "human>robot", "max", "robot_only"]))
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_incremental_updates_equal_full_recompute(
    ops: list[tuple[object, ...]], policy: str
) -> None:
    s = Session(SPEC, policy=policy, **KW)
    s.set_robot_map(robot_map())
    for i, op in enumerate(ops):
        kind = op[0]
        if kind == "edit":
            _, x, y, size, action = op
            with contextlib.suppress(InputError):  # an edit wholly outside is rejected
                s.apply_edits([square(x, y, size, action)], author="ann" if i % 2 else "bob")  # type: ignore[arg-type]
        elif kind == "undo":
            s.undo(op[1])  # type: ignore[arg-type]
        elif kind == "redo":
            s.redo(op[1])  # type: ignore[arg-type]
        elif kind == "hmd":
            s.add_hmd_observation((op[1], op[2]), [[op[1] + 1.0, op[2] + 0.5]])  # type: ignore[operator]
        elif kind == "dyn":
            s.set_dynamic(np.array([[op[1], op[2]]]), ttl=60.0)
        else:
            _, x, y, action = op
            s.set_objects(
                [
                    ObjectFootprint(
                        "o",
                        "box",
                        ((x, y), (x + 0.6, y), (x, y + 0.6)),  # type: ignore[operator]
                        str(action),
                    )
                ]
            )
        s.check_consistency()


@given(
    st.lists(
        st.tuples(
            st.floats(-0.5, 4.5),
            st.floats(-0.5, 3.0),
            st.floats(0.1, 1.0),
            st.sampled_from(["occupy", "free", "unknown", "keepout", "clear"]),
        ),
        min_size=1,
        max_size=6,
    )
)
@settings(max_examples=25, deadline=None)
def test_undo_restores_the_previous_maps_exactly(
    edits: list[tuple[float, float, float, str]],
) -> None:
    s = Session(SPEC, **KW)
    s.set_robot_map(robot_map())
    for x, y, size, action in edits:
        before = (s.layer("augmented"), s.costmap(), s.provenance(), s.keepout_mask())
        s.apply_edits([square(x, y, size, action)])
        s.undo()
        after = (s.layer("augmented"), s.costmap(), s.provenance(), s.keepout_mask())
        for a, b in zip(before, after, strict=True):
            np.testing.assert_array_equal(a, b)
        s.redo()


def test_events_versions_and_changes_since() -> None:
    s = Session(SPEC, **KW)
    got: list[ChangeEvent] = []
    unsub = s.subscribe(got.append)
    s.set_robot_map(robot_map())
    v = s.version
    ids = s.apply_edits([square(0.5, 0.5, 0.5)], author="ann")
    assert ids == [1] and s.version == v + 1
    layers = {e.layer for e in got if e.version == s.version}
    assert {"edits", "augmented", "costmap"} <= layers
    aug_win = next(e.window for e in got if e.version == s.version and e.layer == "augmented")
    cost_win = next(e.window for e in got if e.version == s.version and e.layer == "costmap")
    assert (aug_win.ix0, aug_win.iy0) == (30, 30)
    assert cost_win.ix0 == aug_win.ix0 - 6 and cost_win.ix1 == aug_win.ix1 + 6  # 0.3 m / 0.05
    assert [e.layer for e in s.changes_since(v)] == [e.layer for e in got if e.version > v]
    assert s.changes_since(s.version) == []
    unsub()
    s.set_robot_pose(Pose2(1.0, 2.0, 0.5))
    assert got[-1].layer != "robot_pose" and s.robot_pose == Pose2(1.0, 2.0, 0.5)
    assert s.undo()[0].layer == "edits"
    assert s.undo() == []  # nothing left
    # a client from the future (a previous run) or from too long ago gets a full refresh
    full = s.changes_since(s.version + 5)
    assert {e.layer for e in full} >= {"spec", "augmented", "costmap"}
    assert all(e.window == SPEC.full_window() for e in full)
    assert json.loads(json.dumps(full[0].to_json()))["window"] == [0, 0, 120, 90]


def test_dynamic_obstacles_expire_and_block_even_human_free_cells() -> None:
    s = Session(SPEC, **KW)
    s.set_robot_map(robot_map())
    s.apply_edits([square(1.0, 1.0, 1.0, "free")])
    t0 = time.time()
    s.set_dynamic(np.array([[50, 50], [51, 50]]), ttl=5.0, now=t0)
    assert s.layer("dynamic")[50, 50] == 100
    assert s.layer("augmented")[50, 50] == 0  # the human decision stays in the map
    assert s.costmap()[50, 50] == 254 and s.costmap()[50, 53] == 253
    s.set_dynamic(np.array([[2.0, 0.0]]), ttl=5.0, source="tracker2", now=t0)  # metres
    assert s.layer("dynamic")[20, 60] == 100
    s.expire(now=t0 + 10)
    assert (s.layer("dynamic") == -1).all()
    s.check_consistency()
    assert s.costmap()[50, 50] == 0
    with pytest.raises(InputError, match="ttl"):
        s.set_dynamic(np.zeros((0, 2), np.int64), ttl=0)
    with pytest.raises(InputError, match="dynamic obstacles: expected"):
        s.set_dynamic(np.zeros((3, 3), np.int64))


def test_growing_map_rehomes_layers_and_rerasterises_edits() -> None:
    s = Session(SPEC, **KW)
    s.set_robot_map(robot_map())
    hmd = np.full(SPEC.shape, -1, np.int8)
    hmd[5, 7] = 100
    s.set_hmd_layer(hmd)
    s.apply_edits(
        [{"op": "line", "action": "occupy", "points": [[0.0, 0.0], [7.0, 0.0]], "thickness": 0.1}]
    )
    covered_before = s.layer("edits") == 100
    assert covered_before[:, -1].any()  # clipped at the map's edge
    big, (dx, dy) = SPEC.grow((-2.0, -2.0, 8.0, 4.0))
    s.set_robot_map(np.zeros(big.shape, np.int8), big)
    assert s.spec == big
    assert s.layer("hmd")[5 + dy, 7 + dx] == 100
    covered = s.layer("edits") == 100
    np.testing.assert_array_equal(covered[dy : dy + 90, dx : dx + 120], covered_before)
    assert covered.sum() > covered_before.sum()  # the part that was outside appears
    s.check_consistency()
    # a map on another lattice: layers are resampled, edits still in metres
    other = GridSpec(0.1, 60, 40, (-1.02, -1.0, 0.0))
    s.set_robot_map(np.zeros(other.shape, np.int8), other)
    assert (
        s.layer("hmd")[int((-1.0 + 0.05 * 5.5 + 1.0) / 0.1), int((-1.0 + 0.05 * 7.5 + 1.02) / 0.1)]
        == 100
    )
    s.check_consistency()


def test_persistence_restores_bit_for_bit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import augmap.session.core

    monkeypatch.setattr(augmap.session.core, "HMD_COMPACT_MIN", 0)  # exercise snapshot compaction
    db = tmp_path / "s.sqlite"
    s = Session(SPEC, db=db, policy="human>hmd>robot", **KW)
    s.set_robot_map(robot_map())
    for i in range(30):  # enough HMD patches to trigger a snapshot compaction on the way
        s.add_hmd_observation(
            (0.2 + 0.1 * i, 0.2), np.array([[1.0 + 0.1 * i, 2.0], [4.0, 0.1 * i]])
        )
    s.apply_edits([square(0.5, 0.5, 0.5), LineEdit(Action.OCCUPY, (0, 1), (4, 1), 0.05)], "ann")
    s.apply_edits([CircleEdit(Action.KEEPOUT, (3.0, 3.0), 0.4)], "bob")
    s.apply_edits([RectangleEdit(Action.FREE, (2.0, 0.0), (2.5, 0.5))], "bob")
    s.undo("bob")
    s.set_objects([ObjectFootprint("c1", "chair", ((1.0, 2.5), (1.4, 2.5), (1.4, 2.9)), "occupy")])
    want = {
        name: s.layer(name)
        for name in (
            "augmented",
            "costmap",
            "provenance",
            "keepout",
            "hmd",
            "edits",
            "objects",
            "robot",
        )
    }
    want_logodds = s.hmd_logodds()
    con = sqlite3.connect(db)
    patches = con.execute("SELECT COUNT(*) FROM hmd_patches").fetchone()[0]
    snapshot = con.execute("SELECT COUNT(*) FROM layers WHERE name='hmd'").fetchone()[0]
    con.close()
    assert snapshot == 1 and patches < 30  # compacted on the way, patches after it replayed
    edits = s.edits(include_undone=True)
    s.close()
    r = Session.open(db)
    for name, arr in want.items():
        np.testing.assert_array_equal(r.layer(name), arr, err_msg=name)
    assert r.hmd_logodds().tobytes() == want_logodds.tobytes()
    assert r.edits(include_undone=True) == edits
    assert r.settings()["policy"] == "human>hmd>robot"
    assert r.redo("bob") and r.layer("edits")[25, 65] == 0
    r.close()
    with pytest.raises(StateError, match="already holds a session"):
        Session(SPEC, db=db)
    again = Session.open_or_create(db, SPEC)
    assert again.edits(include_undone=True)[-1]["active"] is True
    again.close()


def test_store_refuses_newer_schema_and_non_sessions(tmp_path: Path) -> None:
    db = tmp_path / "s.sqlite"
    Session(SPEC, db=db).close()
    con = sqlite3.connect(db)
    con.execute("UPDATE meta SET value='7' WHERE key='schema_version'")
    con.commit()
    con.close()
    with pytest.raises(StateError, match="schema version 7 is newer than this augmap supports"):
        Session.open(db)
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t(x)")
    con.commit()
    con.close()
    with pytest.raises(InputError, match="not an augmap session database"):
        Session.open(other)
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(InputError, match="not a usable SQLite database"):
        Session.open(junk)
    with pytest.raises(InputError, match="no such session database"):
        Session.open(tmp_path / "missing.sqlite")


def test_bad_updates_are_rejected_with_names() -> None:
    s = Session(SPEC, **KW)
    with pytest.raises(InputError, match=r"robot map: shape \(3, 3\) does not match"):
        s.set_robot_map(np.zeros((3, 3), np.int8))
    with pytest.raises(InputError, match=r"values must be -1 or 0\.\.100"):
        s.set_robot_map(np.full(SPEC.shape, 300, np.int16))
    with pytest.raises(InputError, match="expected int8"):
        s.set_hmd_layer(np.zeros(SPEC.shape, np.float32))
    with pytest.raises(InputError, match=r"edits\[1\]: the polygon edit covers no cell"):
        s.apply_edits([square(0.5, 0.5, 0.5), square(50.0, 50.0, 1.0)])
    assert s.edits() == []  # all or nothing
    with pytest.raises(InputError, match=r"edits\[0\]: field 'points\.0\.0'"):
        s.apply_edits(
            [{"op": "polygon", "action": "occupy", "points": [[float("nan"), 0], [1, 0], [1, 1]]}]
        )
    with pytest.raises(InputError, match="author"):
        s.apply_edits([square(0.5, 0.5, 0.5)], author="")
    with pytest.raises(InputError, match="unknown layer 'walls'"):
        s.layer("walls")
    with pytest.raises(InputError, match="unknown merge policy"):
        Session(SPEC, policy="loudest")
    with pytest.raises(InputError, match="robot_radius"):
        s.configure(robot_radius=-0.1)
    with pytest.raises(InputError, match="unknown setting"):
        s.configure(colour="red")
    with pytest.raises(InputError, match="field 'polygon' needs >= 3 points"):
        ObjectFootprint("x", "table", ((0, 0), (1, 1)))
    with pytest.raises(InputError, match="field 'action'"):
        ObjectFootprint("x", "table", ((0, 0), (1, 0), (1, 1)), "explode")
    with pytest.raises(InputError, match="missing field 'polygon'"):
        s.set_objects([{"id": "a", "class_name": "table"}])
    with pytest.raises(InputError, match="field 'polygon' must be"):
        s.set_objects([{"id": "a", "class_name": "table", "polygon": [[0, "x"], [1, 0], [1, 1]]}])
    assert s.apply_edits([]) == []
    with pytest.raises(InputError, match="hmd pose"):
        s.set_hmd_pose(np.eye(3))


def test_configure_and_hmd_pose() -> None:
    s = Session(SPEC, costmap=CostmapParams(robot_radius=0.0, inflation_radius=0.0))
    s.set_robot_map(robot_map())
    assert (s.costmap() == 253).sum() == 0
    s.configure(robot_radius=0.1, inflation_radius=0.2, policy="robot_only")
    assert (s.costmap() == 253).sum() > 0 and s.settings()["policy"] == "robot_only"
    assert s.costmap_params == CostmapParams(robot_radius=0.1, inflation_radius=0.2)
    s.configure(unknown="free", lethal_threshold=50)
    assert s.costmap_params.unknown == "free" and s.settings()["lethal_threshold"] == 50
    s.check_consistency()
    s.check_consistency()
    m = np.eye(4)
    m[:3, 3] = [1.0, 2.0, 1.6]
    s.set_hmd_pose(m)
    assert s.hmd_pose is not None and s.hmd_pose.x == pytest.approx(1.0)


def test_concurrent_edits_from_threads(tmp_path: Path) -> None:
    s = Session(SPEC, db=tmp_path / "t.sqlite", synchronous="NORMAL", **KW)
    s.set_robot_map(robot_map())
    ids: list[int] = []
    lock = threading.Lock()

    def work(k: int) -> None:
        for i in range(10):
            got = s.apply_edits([square(0.1 + 0.3 * i, 0.2 + 0.6 * k, 0.25)], author=f"u{k}")
            s.layer("augmented", Window(0, 0, 10, 10))
            with lock:
                ids.extend(got)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(ids) == list(range(1, 41))
    s.check_consistency()
    s.close()
    assert len(Session.open(tmp_path / "t.sqlite").edits()) == 40


CHILD = textwrap.dedent(
    """
    import sys, numpy as np
    from augmap.grid.spec import GridSpec
    from augmap.merge.costmap import CostmapParams
    from augmap.session import Session
    spec = GridSpec(0.05, 120, 90, (-1.0, -1.0, 0.0))
    s = Session(spec, db=sys.argv[1], costmap=CostmapParams(0.1, 0.3))
    s.set_robot_map(np.zeros(spec.shape, np.int8))
    i = 0
    while True:
        x = 0.1 * (i % 40)
        [eid] = s.apply_edits([{"op": "rectangle", "action": "occupy",
                                "points": [[x, 0.5], [x + 0.2, 0.9]]}], author="child")
        print("ACK", eid, flush=True)
        i += 1
    """
)


@pytest.mark.slow
def test_acknowledged_edit_survives_kill_9(tmp_path: Path) -> None:
    db = tmp_path / "crash.sqlite"
    env = dict(os.environ)
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(db)], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout is not None
    acked = 0
    try:
        for line in proc.stdout:
            if line.startswith("ACK"):
                acked = int(line.split()[1])
                if acked >= 25:
                    break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    s = Session.open(db)
    ids = [e["id"] for e in s.edits()]
    assert ids[:acked] == list(range(1, acked + 1))
    assert len(ids) >= acked
    # the restored map is exactly what replaying the stored edits gives
    ref = Session(s.spec, costmap=PARAMS)
    ref.set_robot_map(np.zeros(s.spec.shape, np.int8))
    ref.apply_edits(
        [{k: v for k, v in e.items() if k not in ("id", "time", "active")} for e in s.edits()],
        author="child",
    )
    np.testing.assert_array_equal(s.layer("augmented"), ref.layer("augmented"))
    np.testing.assert_array_equal(s.costmap(), ref.costmap())
    s.check_consistency()


def test_out_of_range_grids_and_settings_change_nothing(tmp_path: Path) -> None:
    db = tmp_path / "s.sqlite"
    s = Session(SPEC, db=db, **KW)  # type: ignore[arg-type]
    s.set_robot_map(robot_map())
    s.apply_edits([RectangleEdit(Action.OCCUPY, (0.0, 0.0), (0.5, 0.5))], author="a")
    v, aug, cost = s.version, s.layer("augmented"), s.costmap()
    bad_specs = [
        (GridSpec(1e-300, 4, 4), "resolution"),
        (GridSpec(5000.0, 4, 4), "resolution"),
        (GridSpec(0.05, 10_000, 10_000), "cells"),
        (GridSpec(0.05, 4, 4, (1e12, 0.0, 0.0)), "origin"),
    ]
    for spec, word in bad_specs:
        with pytest.raises(InputError, match=word):
            s.set_robot_map(np.zeros(spec.shape, dtype=np.int8), spec)
    with pytest.raises(InputError, match="inflation_radius must be at most"):
        s.configure(inflation_radius=1e9)
    with pytest.raises(InputError, match="beyond the map's bound"):
        s.add_hmd_observation((0.0, 0.0), [[2.0**64, 0.0]])
    assert s.version == v and s.spec == SPEC
    np.testing.assert_array_equal(s.layer("augmented"), aug)
    np.testing.assert_array_equal(s.costmap(), cost)
    s.close()
    r = Session.open(db)  # nothing half-written: the same session opens
    assert r.spec == SPEC and r.version == v
    np.testing.assert_array_equal(r.costmap(), cost)
    r.close()


def test_edits_beyond_the_bound_or_too_costly_are_refused() -> None:
    s = Session(SPEC)
    far = {"op": "stroke", "action": "occupy", "points": [[0, 0], [9e6, 1.0]], "width": 0.1}
    with pytest.raises(InputError, match=r"edits\[0\]: the stroke edit spans .* edit bound"):
        s.apply_edits({"edits": [far]})
    zig = [[-0.9 if i % 2 else 4.9, -0.9 + 0.0002 * i] for i in range(20_000)]
    costly = {"op": "stroke", "action": "occupy", "points": zig, "width": 4.0}
    with pytest.raises(InputError, match="split it into smaller edits"):
        s.apply_edits({"edits": [costly]})
    assert s.edits() == []
    # an edit accepted on a large map draws nothing once the map shrinks far below it
    big = GridSpec(0.5, 400, 400, (-100.0, -100.0, 0.0))
    s.set_robot_map(np.zeros(big.shape, dtype=np.int8), big)
    s.apply_edits(
        {"edits": [{"op": "circle", "action": "occupy", "center": [90, 90], "radius": 5}]}
    )
    s.set_robot_map(robot_map(), SPEC)
    assert len(s.edits()) == 1 and (s.layer("edits") == -1).all()
    s.check_consistency()
