"""The fleet hub on a real session, fed the agents' own CDR messages (no network here; the
process tests in test_agents.py run the same code over Zenoh)."""

from __future__ import annotations

import contextlib
import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.fleet.hub import FleetHub
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.link import msgs
from augmap.merge.policy import Source
from augmap.session import Session


def _info(kind: str, aid: str, **kw: object) -> bytes:
    return msgs.string(json.dumps({"kind": kind, "id": aid, **kw}))


def _hub(size: int = 200) -> tuple[Session, FleetHub]:
    s = Session(GridSpec(0.05, size, size, (0.0, 0.0, 0.0)))
    return s, FleetHub(s, None, compose_period=0.0, auto_align=False)


def _grid(aid: str, w: int = 40, h: int = 40) -> tuple[GridSpec, np.ndarray]:
    return GridSpec(0.05, w, h, (0.0, 0.0, 0.0), f"{aid}/world"), np.full((h, w), -1, np.int8)


def test_headsets_placed_fused_with_provenance_and_undo() -> None:
    s, hub = _hub()
    # H1 at (1, 1) unrotated; H2 at (6, 2) turned 90 degrees
    hub.handle("hmd", "H1", "info", _info("hmd", "H1", alignment=[1.0, 1.0, 0.0]))
    hub.handle("hmd", "H2", "info", _info("hmd", "H2", alignment=[6.0, 2.0, math.pi / 2]))
    g1, d1 = _grid("H1")
    d1[10:20, 5:15] = 0
    d1[10, 5:15] = 100  # a wall along x at y = 0.5 m in H1's frame
    hub.handle("hmd", "H1", "map", msgs.occupancy_grid(d1, g1, 1.0))
    g2, d2 = _grid("H2")
    d2[0:4, 0:8] = 100  # 0.4 x 0.2 m block at the H2 frame's origin
    hub.handle("hmd", "H2", "map", msgs.occupancy_grid(d2, g2, 1.0))
    hub.compose()
    hmd = s.layer("hmd")
    # H1's wall: y = 1.5 m in the session -> row 30, x from 1.25 m -> columns 25..34
    assert (hmd[30, 25:35] == 100).all() and (hmd[31:40, 25:35] == 0).all()
    # H2's block, turned: x in [5.8, 6.0], y in [2.0, 2.4] -> columns 116..119, rows 40..47
    assert (hmd[40:48, 116:120] == 100).all()
    assert (hmd >= 0).sum() == 10 * 10 + 32
    names, own = hub.provenance()
    prov = s.provenance()
    assert set(names) == {"hmd/H1", "hmd/H2"}
    assert names[own[30, 30]] == "hmd/H1" and names[own[44, 118]] == "hmd/H2"
    assert (own[prov != Source.HMD] == -1).all()
    st_ = {a["id"]: a for a in hub.status()["agents"]}
    assert st_["H1"]["owned_cells"] == 100 and st_["H2"]["owned_cells"] == 32
    assert st_["H1"]["counts"]["bytes"] > 1600  # its 40 x 40 grid came in
    # each layer message's latency (its header stamp to the session holding it) is counted
    assert hub.status()["latency"]["hmd"]["n"] == 2

    # H1 clears a strip of its wall (an update), then that change is undone: only H1's layer
    # goes back, H2's block is untouched
    clear = msgs.occupancy_grid_update(np.zeros((1, 4), np.int8), 5, 10, "H1/world", 2.0)
    hub.handle("hmd", "H1", "map_updates", clear)
    hub.compose()
    assert (s.layer("hmd")[30, 25:29] == 0).all()
    out = hub.undo("hmd", "H1")
    assert out["undone"] == 1
    hub.compose()
    assert np.array_equal(s.layer("hmd"), hmd)
    assert hub.undo("hmd", "H1")["undone"] == 0  # the first full grid is not a change
    hub.clear("hmd", "H2")
    hub.compose()
    after = s.layer("hmd")
    assert (after[40:48, 116:120] == -1).all() and (after[30, 25:35] == 100).all()
    with pytest.raises(InputError, match="undo history"):
        hub.handle("robot", "R1", "info", _info("robot", "R1"))
        hub.undo("robot", "R1")


def test_headset_tracking_lost_holds_its_layer_back() -> None:
    s, hub = _hub()
    hub.handle("hmd", "H1", "info", _info("hmd", "H1", alignment=[1.0, 1.0, 0.0]))
    g, d = _grid("H1")
    d[:5, :5] = 100
    hub.handle("hmd", "H1", "map", msgs.occupancy_grid(d, g, 1.0))
    hub.compose()
    assert (s.layer("hmd") == 100).sum() == 25
    hub.handle("hmd", "H1", "marker", msgs.string(json.dumps({"tracking": "lost"})))
    hub.compose()
    assert (s.layer("hmd") >= 0).sum() == 0
    assert hub.status()["agents"][0]["tracking"] == "lost"


def test_robots_by_start_pose_fused_and_stale_kept() -> None:
    s, hub = _hub()
    hub.handle("robot", "A", "info", _info("robot", "A"))
    hub.handle("robot", "B", "info", _info("robot", "B", start_pose=[3.0, 0.0, math.pi]))
    ga = GridSpec(0.05, 40, 20, (0.0, 0.0, 0.0), "A/map")
    da = np.full((20, 40), -1, np.int8)
    da[:12] = 0  # A saw y < 0.6 m
    da[5, :] = 100
    hub.handle("robot", "A", "map", msgs.occupancy_grid(da, ga, 1.0))
    gb = GridSpec(0.05, 40, 20, (0.0, -1.0, 0.0), "B/map")
    db = np.full((20, 40), -1, np.int8)
    db[:12] = 0  # B saw y < -0.4 m of its frame: y > 0.4 m in the session
    db[5, :] = 100  # B's wall at y = -0.725 m in B's frame -> y = 0.725 m in the session
    hub.handle("robot", "B", "map", msgs.occupancy_grid(db, gb, 1.0))
    hub.compose()
    st_ = {a["id"]: a for a in hub.status()["agents"]}
    assert st_["A"]["placed_by"] == "reference" and st_["B"]["placed_by"] == "start_pose"
    robot, spec = s.layer("robot"), s.spec
    # A's wall row (y 0.25..0.30) and B's (y 0.70..0.75 after the turn) in the session grid
    for y in (0.275, 0.725):
        iy = int(spec.world_to_cell([[1.0, y]])[0, 1])
        ix0, ix1 = (int(v) for v in spec.world_to_cell([[1.05, y], [1.95, y]])[:, 0])
        assert (robot[iy, ix0 : ix1 + 1] == 100).all(), y
    names, own = hub.owners("robot")
    assert names == ["robot/A", "robot/B"]
    iy, ix = (int(v) for v in spec.world_to_cell([[2.5, 0.725]])[0][::-1])
    assert names[own[iy, ix]] == "robot/B"
    # where both saw free space the fused value is surer than either
    iy, ix = (int(v) for v in spec.world_to_cell([[1.5, 0.5]])[0][::-1])
    assert robot[iy, ix] == 0
    # B's process dies: stale, its map stays
    hub.handle("robot", "B", "gone", b"")
    hub.compose()
    assert {a["id"]: a["state"] for a in hub.status()["agents"]} == {"A": "live", "B": "stale"}
    assert np.array_equal(s.layer("robot"), robot)


def test_update_outside_the_grid_is_refused_and_nothing_changes() -> None:
    _, hub = _hub()
    hub.handle("hmd", "H1", "info", _info("hmd", "H1", alignment=[0.0, 0.0, 0.0]))
    g, d = _grid("H1", 10, 10)
    hub.handle("hmd", "H1", "map", msgs.occupancy_grid(d, g, 1.0))
    bad = msgs.occupancy_grid_update(np.zeros((3, 3), np.int8), 9, 9, "H1/world", 1.0)
    with pytest.raises(InputError, match="outside its 10x10 grid"):
        hub.handle("hmd", "H1", "map_updates", bad)
    assert hub.agents[("hmd", "H1")].data is not None
    assert (hub.agents[("hmd", "H1")].data == -1).all()


@given(
    st.sampled_from(["map", "map_updates", "pose", "info", "marker"]),
    st.binary(max_size=200),
)
def test_fuzz_messages(leaf: str, data: bytes) -> None:
    _, hub = _hub(20)
    with contextlib.suppress(InputError, ValueError):
        hub.handle("hmd", "H1", leaf, data)


def test_headset_aligned_by_a_marker_on_a_robot() -> None:
    _, hub = _hub()
    hub.handle("robot", "R", "info", _info("robot", "R"))
    gr = GridSpec(0.05, 100, 100, (0.0, 0.0, 0.0), "R/map")
    hub.handle("robot", "R", "map", msgs.occupancy_grid(np.zeros((100, 100), np.int8), gr, 1.0))
    hub.handle("robot", "R", "pose", msgs.pose_stamped(Pose2(2.0, 1.0, math.pi / 2), "R/map", 1))
    hub.handle("hmd", "H", "info", _info("hmd", "H"))
    assert hub.status()["agents"][0]["tracking"] == "uninitialised"
    # the headset sees the marker (on the robot's base) 1 m ahead of its own origin
    sighting = np.eye(4)
    sighting[0, 3] = 1.0
    seen = {"robot": "R", "T_hmd_marker": sighting.tolist()}
    hub.handle("hmd", "H", "marker", msgs.string(json.dumps(seen)))
    st = {a["id"]: a for a in hub.status()["agents"]}
    assert st["H"]["tracking"] == "tracking" and st["H"]["placed_by"] == "marker"
    x, y, yaw = st["H"]["placement"]
    # map <- hmd = robot pose @ inv(sighting): the headset stands 1 m behind the robot
    assert (x, y) == pytest.approx((2.0, 0.0), abs=1e-9) and yaw == pytest.approx(math.pi / 2)
    with pytest.raises(InputError, match="no pose in the session"):
        hub.handle("hmd", "H", "marker", msgs.string(json.dumps({**seen, "robot": "Q"})))
