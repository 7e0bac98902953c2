"""The plan endpoint goes around keep-out zones and names the zone a refused goal lies in;
``/api/cell`` tells why a cell is what it is."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from fastapi.testclient import TestClient

from augmap.session import Session

from .conftest import SPEC

# a keep-out wall across the room, open at the top: x 0.8..1.2 m, y from the bottom wall to 1.6
ZONE = {"op": "rectangle", "action": "keepout", "points": [[0.8, -0.5], [1.2, 1.6]]}


def keepout_cells(client: TestClient) -> np.ndarray:
    j = client.get("/api/layers/keepout.json").json()
    return np.array(j["data"], dtype=np.int16).reshape(SPEC.height, SPEC.width)


def test_plan_goes_around_a_keepout_zone(client: TestClient) -> None:
    straight = client.post("/api/plan", json={"start": [0.0, 0.5], "goal": [2.0, 0.5]}).json()
    assert straight["length_m"] == pytest.approx(2.0, abs=0.1)
    r = client.post("/api/edits", json={"edits": [ZONE], "author": "alice"})
    assert r.status_code == 200
    zone_id = r.json()["ids"][0]
    r = client.post("/api/plan", json={"start": [0.0, 0.5], "goal": [2.0, 0.5]})
    assert r.status_code == 200, r.text
    path = np.array(r.json()["path"])
    assert r.json()["length_m"] > 3.0  # up and over the zone's end at y = 1.6
    assert path[:, 1].max() > 1.6
    keep = keepout_cells(client)
    cells = SPEC.world_to_cell(path)
    # every vertex, and every point along the segments, is outside the zone
    dense = np.concatenate([np.linspace(a, b, 50) for a, b in itertools.pairwise(path)])
    dc = SPEC.world_to_cell(dense)
    assert not keep[cells[:, 1], cells[:, 0]].any() and not keep[dc[:, 1], dc[:, 0]].any()

    # a goal (or a start) inside the zone: refused, naming the zone, its edit and author
    r = client.post("/api/plan", json={"start": [0.0, 0.5], "goal": [1.0, 0.5]})
    assert r.status_code == 409
    why = r.json()["error"]
    assert "goal (1.00, 0.50) m is inside keep-out zone" in why, why
    assert f"edit #{zone_id}" in why and "alice" in why and "must not enter" in why
    r = client.post("/api/plan", json={"start": [1.0, 1.0], "goal": [2.0, 0.5]})
    assert r.status_code == 409 and "start (1.00, 1.00) m is inside keep-out" in r.json()["error"]
    # a goal blocked by an ordinary wall keeps the planner's words
    r = client.post("/api/plan", json={"start": [0.0, 0.5], "goal": [2.5, 2.0]})
    assert r.status_code == 409 and "not traversable" in r.json()["error"]


def test_plan_without_a_robot_pose_says_how_to_give_one(client: TestClient) -> None:
    r = client.post("/api/plan", json={"goal": [2.0, 0.5]})
    assert r.status_code == 409
    assert "no robot pose yet" in r.json()["error"] and "'start'" in r.json()["error"]


def test_cell_explains_edits_sources_and_costs(client: TestClient, session: Session) -> None:
    poly = {"op": "polygon", "action": "occupy", "points": [[0, 0], [0.5, 0], [0.5, 0.5]]}
    ids = client.post("/api/edits", json={"edits": [poly, ZONE], "author": "bob"}).json()["ids"]

    c = client.get("/api/cell", params={"x": 0.4, "y": 0.1}).json()
    assert c["inside"] and c["layers"]["augmented"] == 100
    assert c["source"]["name"] == "human edit"
    assert c["edit"]["id"] == ids[0] and c["edit"]["author"] == "bob"
    assert c["edit"]["op"] == "polygon" and c["keepout_edit"] is None
    assert f"edit #{ids[0]}" in c["why"] and c["chain"][0].startswith("human: edit #")

    wall = client.get("/api/cell", params={"x": -0.99, "y": 1.0}).json()  # the left wall
    assert wall["source"]["name"] == "robot (SLAM)" and wall["edit"] is None
    assert wall["layers"]["costmap"] == 254 and "lethal: an obstacle" in wall["why"]

    k = client.get("/api/cell", params={"x": 1.0, "y": 0.5}).json()
    assert k["layers"]["keepout"] and k["keepout_edit"]["id"] == ids[1]
    assert k["layers"]["costmap"] == 254 and "keep-out" in k["why"]
    assert any(f"keep-out: inside edit #{ids[1]}" in s for s in k["chain"])

    # 0.2 m from the left wall: inflated (robot radius 0.1, inflation 0.3), the distance named
    near = client.get("/api/cell", params={"x": -0.775, "y": 1.0}).json()
    assert near["layers"]["costmap"] < 253 and near["layers"]["costmap"] > 0
    assert "graded (inflation): 0.20 m from the obstacle cell (0, " in near["why"], near["why"]

    # undo the zone: the cell no longer names it
    client.post("/api/undo", json={})
    k = client.get("/api/cell", params={"x": 1.0, "y": 0.5}).json()
    assert not k["layers"]["keepout"] and k["keepout_edit"] is None and k["edits"] == []

    # a clear after the polygon: the sensors decide again, and the chain says so
    clear = {"op": "rectangle", "action": "clear", "points": [[0.3, 0.0], [0.5, 0.2]]}
    client.post("/api/edits", json={"edits": [clear]})
    c = client.get("/api/cell", params={"x": 0.4, "y": 0.1}).json()
    assert c["edit"] is None and c["layers"]["augmented"] == 0
    assert [e["id"] for e in c["edits"]] == [ids[0], ids[0] + 2]
    assert "cleared earlier edits" in c["chain"][0]

    out = client.get("/api/cell", params={"x": 50, "y": 0}).json()
    assert out["inside"] is False and "outside the map" in out["why"]
    assert client.get("/api/cell", params={"x": "nan", "y": 0}).status_code == 422
    assert client.get("/api/cell", params={"x": 1}).status_code == 422
