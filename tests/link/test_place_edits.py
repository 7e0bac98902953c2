"""The session paints an edit where its anchors carried it; the log keeps it as accepted."""

from __future__ import annotations

import numpy as np

from augmap.edits.ops import Action, LineEdit
from augmap.grid.spec import GridSpec
from augmap.session import Session


def test_place_edits_moves_the_paint_not_the_log(tmp_path) -> None:
    spec = GridSpec(0.05, 200, 100)
    s = Session(spec, db=tmp_path / "s.sqlite")
    s.set_robot_map(np.zeros(spec.shape, dtype=np.int8))
    [eid] = s.apply_edits(
        [{"op": "line", "action": "occupy", "points": [[2.0, 1.5], [6.0, 1.5]], "thickness": 0.1}]
    )
    row = lambda y: int(y / 0.05)  # noqa: E731
    assert (s.layer("edits")[row(1.5), 60:100] == 100).all()
    moved = LineEdit(action=Action.OCCUPY, start=(2.0, 1.0), end=(6.0, 1.0), thickness=0.1)
    events = s.place_edits({eid: moved})
    assert {e.layer for e in events} >= {"edits", "augmented", "costmap"}
    ed = s.layer("edits")
    assert (ed[row(1.0), 60:100] == 100).all() and (ed[row(1.5), 60:100] != 100).all()
    assert s.edits()[0]["points"] == [[2.0, 1.5], [6.0, 1.5]]  # accepted geometry kept
    # undo and redo keep the placement
    s.undo()
    assert (s.layer("edits")[row(1.0), 60:100] != 100).all()
    s.redo()
    assert (s.layer("edits")[row(1.0), 60:100] == 100).all()
    # a grid change re-paints the placed geometry too
    big = GridSpec(0.05, 300, 120)
    s.set_robot_map(np.zeros(big.shape, dtype=np.int8), big)
    assert (s.layer("edits")[row(1.0), 60:100] == 100).all()
    s.close()


def test_live_slam_moves_an_edit_after_the_loop_closes(endpoint: str) -> None:
    """The whole chain in one process: scans of a synthetic loop into the link's SLAM, an edit
    accepted before the loop closes, placed anew once the closure moves its nodes."""
    import time

    from augmap.link import msgs
    from augmap.link.service import LinkConfig, RobotLink
    from augmap.link.zenoh_link import ZenohLink, ZenohOptions
    from tests.slam.synthetic import loop_path, make_scans

    truth = loop_path()
    scans = make_scans(truth, seed=0, odom_drift=0.05)
    spec = GridSpec(0.05, 100, 100, (-2.0, -2.0, 0.0))
    s = Session(spec)
    link = RobotLink(
        s,
        ZenohLink(ZenohOptions(listen=(endpoint,))),
        LinkConfig(slam=True, map_period=0.2, output_period=0.05),
    )
    # local SLAM tracks this loop closely (the closure bends the corridor by a few mm,
    # measured 2.6 mm): place even that
    link.anchors.tolerance = 0.001
    link.start()
    try:
        for i, r in enumerate(scans):
            link.ingest.add_transform("odom", "base_link", r.timestamp, r.odom)
            link.ingest.add_scan(
                msgs.Scan(
                    r.timestamp, "base_link", r.angle_min, r.angle_increment, r.range_min,
                    r.range_max, r.ranges, r.timestamp_text,
                )
            )  # fmt: skip
            if i == 380:  # late in the lap, before the closure: draw on the wall near the robot
                assert link.slam is not None and link.slam.wait_idle(120)
                p = link.slam.mapper.poses[-1]
                a = p.apply(np.array([[-1.0, -1.2], [1.0, -1.2]]))
                s.apply_edits(
                    [{"op": "line", "action": "occupy", "points": a.tolist(), "thickness": 0.05}]
                )
                t0 = time.monotonic()
                while not link.anchors.anchors and time.monotonic() - t0 < 10:
                    time.sleep(0.05)
                assert link.anchors.anchors, "the edit was not anchored"
        assert link.slam.wait_idle(300)
        assert link.slam.mapper.loop_closures > 0
        placed = s.placed_edits()
        a = next(iter(link.anchors.anchors.values()))
        from augmap.link.anchors import edit_points

        now = link.anchors.placed(a, link.slam.mapper.node_poses())
        shift = float(np.hypot(*(now - edit_points(a.edit)).T).max())
        assert shift > 0.001, shift  # the closure moved the nodes that drew the wall
        placed = s.placed_edits()
        assert set(placed) == {a.edit_id}
        # what the session paints is where the anchors carried the edit (within the tolerance)
        assert float(np.hypot(*(edit_points(placed[a.edit_id]) - now).T).max()) <= 0.001
        assert s.edits()[0]["points"] == [list(map(float, p)) for p in edit_points(a.edit)]
    finally:
        link.stop()
