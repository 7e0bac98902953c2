"""Edit log: undo / redo semantics, incremental raster equals replay."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.edits.log import FREE, NONE, OCCUPIED, UNKNOWN, EditLog, EditRaster
from augmap.edits.ops import Action, CircleEdit, Edit, PolygonEdit, RectangleEdit

SPEC_ARGS = (0.1, 40, 30)


def rect(x0: float, y0: float, x1: float, y1: float, action: Action = Action.OCCUPY) -> Edit:
    return RectangleEdit(action, (x0, y0), (x1, y1))


def test_global_and_per_author_undo_redo() -> None:
    log = EditLog()
    _a1, _ = log.append(rect(0, 0, 1, 1), "ann", 1.0)
    b1, _ = log.append(rect(1, 1, 2, 2), "bob", 2.0)
    a2, _ = log.append(rect(2, 2, 3, 3), "ann", 3.0)
    assert [r.id for r in log.active()] == [1, 2, 3]
    assert log.undo("bob").id == b1.id  # type: ignore[union-attr]
    assert log.undo().id == a2.id  # type: ignore[union-attr]  # global: the latest active
    assert [r.id for r in log.active()] == [1]
    assert log.redo().id == a2.id  # type: ignore[union-attr]  # the most recently undone
    assert log.redo("ann") is None  # ann has nothing left to redo
    assert log.redo("bob").id == b1.id  # type: ignore[union-attr]
    assert log.redo() is None
    assert log.undo("carl") is None


def test_new_edit_ends_only_its_authors_redo() -> None:
    log = EditLog()
    log.append(rect(0, 0, 1, 1), "ann", 1.0)
    log.append(rect(1, 1, 2, 2), "bob", 2.0)
    log.undo("ann")
    log.undo("bob")
    _, ended = log.append(rect(0, 0, 3, 3), "ann", 3.0)
    assert [r.id for r in ended] == [1]
    assert log.redo("ann") is None
    assert log.redo().id == 2  # type: ignore[union-attr]
    assert not log.get(1).active and not log.get(1).redoable  # stays in history


def test_restored_log_keeps_ids_and_redo_order() -> None:
    log = EditLog()
    for i in range(4):
        log.append(rect(i, 0, i + 1, 1), "ann", float(i))
    log.undo()
    log.undo()
    again = EditLog(log.records)
    assert again.next_id == 5
    assert again.redo().id == 3  # type: ignore[union-attr]
    assert again.undo().id == 3  # type: ignore[union-attr]


def test_raster_codes_and_clear() -> None:
    from augmap.grid.spec import GridSpec

    spec = GridSpec(*SPEC_ARGS)
    log = EditLog()
    r = EditRaster(spec)
    for e in (
        rect(0, 0, 1, 1),
        rect(0.5, 0.5, 1.5, 1.5, Action.FREE),
        rect(2, 2, 3, 3, Action.UNKNOWN),
        rect(0, 0, 3, 3, Action.KEEPOUT),
        CircleEdit(Action.CLEAR, (2.5, 2.5), 0.3),
    ):
        rec, _ = log.append(e, "ann")
        r.apply(rec)
    assert r.codes[2, 2] == OCCUPIED and r.codes[7, 7] == FREE and r.codes[22, 22] == UNKNOWN
    assert r.keepout[2, 2] and not r.keepout[25, 25] and r.codes[25, 25] == NONE
    ros = r.ros_values()
    assert ros[2, 2] == 100 and ros[7, 7] == 0 and ros[22, 22] == -1 and ros[29, 39] == -1


edit_st = st.builds(
    lambda x, y, w, h, a, poly: (
        PolygonEdit(a, ((x, y), (x + w, y), (x + w / 2, y + h)))
        if poly
        else RectangleEdit(a, (x, y), (x + w, y + h))
    ),
    st.floats(-0.5, 3.5),
    st.floats(-0.5, 2.5),
    st.floats(0.1, 2.0),
    st.floats(0.1, 2.0),
    st.sampled_from(list(Action)),
    st.booleans(),
)


@given(
    st.lists(st.tuples(edit_st, st.sampled_from(["ann", "bob"])), min_size=1, max_size=12),
    st.lists(st.sampled_from(["undo", "undo-ann", "redo", "redo-bob"]), max_size=8),
)
@settings(max_examples=60, deadline=None)
def test_incremental_raster_equals_replay(edits: list[tuple[Edit, str]], ops: list[str]) -> None:
    from augmap.grid.spec import GridSpec

    spec = GridSpec(*SPEC_ARGS)
    log = EditLog()
    r = EditRaster(spec)
    history = []
    for e, a in edits:
        rec, _ = log.append(e, a)
        r.apply(rec)
        history.append((r.codes.copy(), r.keepout.copy()))
    for op in ops:
        name, _, who = op.partition("-")
        rec = log.undo(who or None) if name == "undo" else log.redo(who or None)
        if rec is not None:
            r.repaint(r.window_of(rec), log.records)
        ref = EditRaster.build(spec, log.records)
        np.testing.assert_array_equal(r.codes, ref.codes)
        np.testing.assert_array_equal(r.keepout, ref.keepout)
    # undo of the latest edit restores the raster before it, exactly
    if not ops and len(history) >= 2:
        rec = log.undo()
        assert rec is not None
        r.repaint(r.window_of(rec), log.records)
        np.testing.assert_array_equal(r.codes, history[-2][0])
        np.testing.assert_array_equal(r.keepout, history[-2][1])
