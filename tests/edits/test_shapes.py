"""Degenerate shapes are refused when an edit is accepted, naming the edit and the fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from augmap.edits.ops import Action, LineEdit, check_shape
from augmap.errors import InputError
from augmap.grid.spec import GridSpec
from augmap.session import Session

SPEC = GridSpec(0.05, 80, 60, (-1.0, -0.5, 0.0), "map")


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        ({"op": "line", "action": "occupy", "points": [[1, 1], [1, 1]]}, "zero length"),
        ({"op": "rectangle", "action": "keepout", "points": [[0, 0], [0, 2]]}, "zero area"),
        ({"op": "rectangle", "action": "occupy", "points": [[0.5, 1], [0.5, 1]]}, "zero area"),
        (
            {"op": "polygon", "action": "occupy", "points": [[0, 0], [1, 1], [2, 2]]},
            "zero area",
        ),
        (
            {"op": "polygon", "action": "keepout", "points": [[1, 1], [1, 1], [1, 1]]},
            "zero area",
        ),
    ],
)
def test_degenerate_shapes_are_refused_by_the_session(edit: dict, words: str) -> None:
    s = Session(SPEC)
    s.set_robot_map(np.zeros(SPEC.shape, dtype=np.int8))
    v = s.version
    with pytest.raises(InputError, match=rf"edits\[0\]: the \w+ .*{words}"):
        s.apply_edits([edit], author="t")
    assert s.version == v and s.edits() == []
    # an edit beside it in the same request is refused with it (all or nothing)
    good = {"op": "circle", "action": "occupy", "center": [1, 1], "radius": 0.2}
    with pytest.raises(InputError, match=r"edits\[1\]"):
        s.apply_edits([good, edit], author="t")
    assert s.edits() == []


def test_shapes_that_are_not_degenerate_pass() -> None:
    s = Session(SPEC)
    s.set_robot_map(np.zeros(SPEC.shape, dtype=np.int8))
    ids = s.apply_edits(
        [
            {"op": "line", "action": "occupy", "points": [[0, 0], [0, 0.001]]},
            {"op": "rectangle", "action": "keepout", "points": [[0, 0], [0.1, 0.1]]},
            {"op": "polygon", "action": "occupy", "points": [[0, 0], [1, 0], [0, 0.1]]},
            {"op": "stroke", "action": "occupy", "points": [[1, 1]], "width": 0.1},  # a dot
        ],
        author="t",
    )
    assert len(ids) == 4
    # a 1 m wall far from the origin is no zero-length line
    check_shape(LineEdit(Action.OCCUPY, (5e6, 5e6), (5e6, 5e6 + 1.0)))


def test_a_stored_zero_length_line_still_opens(tmp_path: Path) -> None:
    """Logs written before the rule hold such lines: the session opens and keeps them."""
    db = tmp_path / "s.sqlite"
    s = Session(SPEC, db=db)
    s.set_robot_map(np.zeros(SPEC.shape, dtype=np.int8))
    s.apply_edits([{"op": "line", "action": "occupy", "points": [[0, 0], [1, 0]]}], author="t")
    s.close()
    import sqlite3

    with sqlite3.connect(db) as c:
        c.execute(
            "UPDATE edits SET body = ? WHERE id = 1",
            ('{"op": "line", "action": "occupy", "points": [[0.5, 0.5], [0.5, 0.5]]}',),
        )
    r = Session.open(db)
    try:
        assert [e["points"] for e in r.edits()] == [[[0.5, 0.5], [0.5, 0.5]]]
        ix, iy = SPEC.world_to_cell(np.array([[0.5, 0.5]]))[0]
        assert r.layer("edits")[iy, ix] == 100
    finally:
        r.close()
