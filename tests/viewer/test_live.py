"""The live Foxglove server, through a client speaking the Foxglove WebSocket protocol."""

from __future__ import annotations

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.viewer import messages as m
from augmap.viewer.live import FoxgloveLive, wait_for

from .fgclient import FoxgloveClient


@pytest.fixture
def live(session):
    srv = FoxgloveLive(session, port=0, write=True, rate_hz=50, full_interval=0.2)
    yield srv
    srv.close()


def test_grid_and_scene_reach_a_client(live, session) -> None:
    c = FoxgloveClient(f"ws://127.0.0.1:{live.port}")
    try:
        assert c.pump(lambda: bool(c.server_info))
        assert "clientPublish" in c.server_info["capabilities"]
        grid_sub = c.subscribe("/augmap/map")
        scene_sub = c.subscribe("/augmap/scene")
        grid = c.wait_message(grid_sub)
        spec = session.spec
        assert grid.column_count == spec.width
        assert len(grid.data) == spec.width * spec.height * grid.cell_stride
        assert abs(grid.cell_size.x - spec.resolution) < 1e-12
        offs = {f.name: f.offset for f in grid.fields}
        cost = m.decode_grid(grid.data, grid.column_count, grid.cell_stride, offs["cost"])
        assert np.array_equal(cost, session.costmap())
        scene = c.wait_message(
            scene_sub, lambda s: any(e.id.startswith("edit/") for e in s.entities)
        )
        ids = {e.id for e in scene.entities}
        assert {"edit/1", "edit/2", "object/t1", "object/c1"} <= ids
        # a change made in the session reaches the client as a window update, then a full grid
        upd_sub = c.subscribe("/augmap/map_update")
        session.apply_edits(
            [{"op": "circle", "action": "occupy", "center": [4.0, 1.0], "radius": 0.2}]
        )
        upd = c.wait_message(upd_sub)
        assert 0 < upd.column_count < spec.width
        grid2 = c.wait_message(
            grid_sub,
            lambda g: np.array_equal(
                m.decode_grid(g.data, g.column_count, g.cell_stride, offs["occupancy"], True),
                session.layer("augmented"),
            ),
        )
        assert grid2 is not None
    finally:
        c.close()


def test_client_polygon_becomes_an_edit_and_undo_service_removes_it(live, session) -> None:
    c = FoxgloveClient(f"ws://127.0.0.1:{live.port}")
    try:
        assert c.pump(lambda: bool(c.server_info))
        n0 = len(session.edits())
        cid = c.advertise("/augmap/edit/keepout", schema_name="geometry_msgs/PolygonStamped")
        poly = {
            "header": {"frame_id": "map"},
            "polygon": {
                "points": [
                    {"x": 2.5, "y": 0.2, "z": 0},
                    {"x": 3.5, "y": 0.2, "z": 0},
                    {"x": 3.0, "y": 1.0, "z": 0},
                ]
            },
        }
        c.publish(cid, poly)
        assert wait_for(lambda: len(session.edits()) == n0 + 1)
        e = session.edits()[-1]
        assert e["op"] == "polygon" and e["action"] == "keepout"
        assert e["author"].startswith("foxglove/")
        # clicked points: three corners, then the first again closes the polygon
        pid = c.advertise("/augmap/edit/occupy", schema_name="geometry_msgs/PointStamped")
        for x, y in [(0.5, 3.0), (1.0, 3.0), (1.0, 3.4), (0.52, 3.02)]:
            c.publish(pid, {"point": {"x": x, "y": y, "z": 0.0}})
        assert wait_for(lambda: len(session.edits()) == n0 + 2)
        assert session.edits()[-1]["points"] == [[0.5, 3.0], [1.0, 3.0], [1.0, 3.4]]
        res = c.call("/augmap/undo", {})
        assert res["ok"] and res["undo"] == [session.edits(include_undone=True)[-1]["id"]]
        assert len(session.edits()) == n0 + 1
        # bad input: a status message, the server keeps serving
        c.publish(cid, {"polygon": {"points": [{"x": 1e400, "y": 0}]}})
        c.publish(cid, b"\xff\xfe")
        assert c.pump(lambda: len(c.statuses) >= 2)
        assert len(session.edits()) == n0 + 1
        with pytest.raises(RuntimeError, match="goal"):
            c.call("/augmap/plan", {"goal": "nowhere"})
        plan = c.call("/augmap/plan", {"start": [0.0, 1.5], "goal": [3.0, 1.5]}, timeout=120)
        assert plan["ok"] and plan["length_m"] > 3.0 - 1e-6
    finally:
        c.close()


def test_read_only_by_default_and_no_remote_writes(session) -> None:
    with FoxgloveLive(session, port=0) as srv:
        c = FoxgloveClient(f"ws://127.0.0.1:{srv.port}")
        try:
            assert c.pump(lambda: bool(c.server_info))
            assert "clientPublish" not in c.server_info["capabilities"]
            assert not c.services
        finally:
            c.close()
    with pytest.raises(InputError, match="loopback"):
        FoxgloveLive(session, host="0.0.0.0", port=0, write=True)
