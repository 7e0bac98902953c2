"""The REST API and the /ws stream, driven in-process against a real Session on SQLite."""

from __future__ import annotations

import base64
import io
import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient
from PIL import Image

from augmap.grid.mapio import write_map
from augmap.session import Session

from .conftest import SPEC, make_client, room

POLY = {"op": "polygon", "action": "occupy", "points": [[0.5, 0.5], [1.0, 0.5], [1.0, 1.0]]}


def layer(client: TestClient, name: str) -> np.ndarray:
    j = client.get(f"/api/layers/{name}.json", params={"encoding": "base64"}).json()
    dt = np.int8 if j["dtype"] == "int8" else np.uint8
    return np.frombuffer(base64.b64decode(j["data"]), dtype=dt).reshape(
        j["spec"]["height"], j["spec"]["width"]
    )


def cell(x: float, y: float) -> tuple[int, int]:
    ix, iy = SPEC.world_to_cell([[x, y]])[0]
    return int(iy), int(ix)


def test_openapi_and_health(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    for path in (
        "/api/map",
        "/api/edits",
        "/api/undo",
        "/api/redo",
        "/api/robot/map",
        "/api/hmd/mesh",
        "/api/hmd/pose",
        "/api/alignment",
        "/api/export",
        "/api/costmap",
        "/api/objects",
        "/healthz",
        "/api/layers/{name}.png",
    ):
        assert path in schema["paths"], path
    body = schema["paths"]["/api/edits"]["post"]["requestBody"]["content"]["application/json"]
    ref = body["schema"].get("$ref", "")  # the body model, documented once in components
    model = schema["components"]["schemas"][ref.rsplit("/", 1)[-1]] if ref else body["schema"]
    assert "edits" in model["properties"]
    h = client.get("/healthz").json()
    assert h["status"] == "ok" and h["version"] >= 1
    assert client.get("/docs").status_code == 200


def test_map_and_layers_match_the_session(client: TestClient, session: Session) -> None:
    info = client.get("/api/map").json()
    assert info["spec"]["width"] == 80 and info["version"] == session.version
    assert set(info["layers"]) >= {"robot", "augmented", "costmap", "keepout", "hmd", "edits"}
    np.testing.assert_array_equal(layer(client, "robot"), room())
    lst = client.get("/api/layers/augmented.json").json()
    np.testing.assert_array_equal(
        np.array(lst["data"], dtype=np.int8).reshape(60, 80), session.layer("augmented")
    )
    cost = client.get("/api/costmap").json()
    assert cost["dtype"] == "uint8" and len(cost["data"]) == 80 * 60
    assert max(cost["data"]) == 255 and 254 in cost["data"]
    occ = client.get("/api/costmap", params={"format": "occupancy"}).json()
    assert set(occ["data"]) <= set(range(-1, 101)) and 100 in occ["data"]
    png = client.get("/api/layers/costmap.png", params={"scale": 2})
    assert png.headers["content-type"] == "image/png"
    assert Image.open(io.BytesIO(png.content)).size == (160, 120)


@pytest.mark.parametrize(
    "path",
    [
        "/api/layers/nothing.json",
        "/api/layers/..%2F..%2Fsession.json",
        "/static/../app.py",
        "/static/..%2Fapp.py",
        "/static/%2e%2e/app.py",
        "/api/layers/robot.txt",
    ],
)
def test_unknown_names_and_traversal_are_404(client: TestClient, path: str) -> None:
    r = client.get(path)
    assert r.status_code == 404
    assert "import" not in r.text


def test_post_edits_undo_redo(client: TestClient, session: Session) -> None:
    iy, ix = cell(0.85, 0.6)
    assert layer(client, "augmented")[iy, ix] == 0
    r = client.post("/api/edits", json={"edits": [POLY], "author": "ana"})
    assert r.status_code == 200, r.text
    ids, v = r.json()["ids"], r.json()["version"]
    assert len(ids) == 1 and v == session.version
    assert layer(client, "augmented")[iy, ix] == 100
    assert layer(client, "costmap")[iy, ix] == 254
    edits = client.get("/api/edits").json()["edits"]
    assert edits[-1]["id"] == ids[0] and edits[-1]["author"] == "ana" and edits[-1]["active"]
    u = client.post("/api/undo").json()
    assert u["edit"]["id"] == ids[0] and u["edit"]["active"] is False
    assert layer(client, "augmented")[iy, ix] == 0
    assert client.post("/api/redo", json={"author": "ana"}).json()["edit"]["id"] == ids[0]
    assert layer(client, "augmented")[iy, ix] == 100
    assert client.post("/api/redo").json()["edit"] is None
    # bare list and keep-out
    k = {"op": "rectangle", "action": "keepout", "points": [[2.0, 1.0], [2.5, 1.5]]}
    assert client.post("/api/edits", json=[k]).status_code == 200
    kiy, kix = cell(2.2, 1.2)
    assert layer(client, "keepout")[kiy, kix] == 100
    assert layer(client, "costmap")[kiy, kix] == 254


@pytest.mark.parametrize(
    ("body", "status", "needle"),
    [
        ('{"edits": [', 400, "line 1 column"),
        (
            '{"edits":[{"op":"polygon","action":"occupy","points":[[NaN,0],[1,0],[1,1]]}]}',
            422,
            "NaN",
        ),
        (
            '{"edits":[{"op":"polygon","action":"occupy","points":[[1e999,0],[1,0],[1,1]]}]}',
            422,
            "edits[0]",
        ),
        (
            '{"edits":[{"op":"polygon","action":"occupy","points":[[50,50],[51,50],[51,51]]}]}',
            422,
            "edits[0]",
        ),
        ('{"edits": [{"op": "blob", "action": "occupy"}]}', 422, "edits[0]"),
        ('{"edits": [{"op": "line", "action": "occupy", "points": [[0, 0]]}]}', 422, "points"),
        (
            '{"edits": [{"op": "circle", "action": "paint", "center": [0, 0], "radius": 1}]}',
            422,
            "action",
        ),
        ('{"edits": "polygon"}', 422, "edits"),
        ('{"edits": []}', 422, "no edits"),
        ("[1, 2]", 422, "edits[0]"),
        ("\xff\xfe", 400, "UTF-8"),
    ],
)
def test_bad_edits_get_clear_4xx(
    client: TestClient, session: Session, body: str, status: int, needle: str
) -> None:
    v = session.version
    r = client.post(
        "/api/edits",
        content=body.encode("latin-1") if body.startswith("\xff") else body.encode(),
        headers={"content-type": "application/json"},
    )
    assert r.status_code == status, r.text
    assert needle in r.json()["error"]
    assert session.version == v  # nothing applied


def test_size_limits(session: Session) -> None:
    with make_client(
        session, max_json_bytes=2000, max_edits_per_request=3, max_points_per_edit=10
    ) as c:
        big = {"edits": [POLY] * 50}
        r = c.post("/api/edits", json=big)
        assert r.status_code == 413 and "limit" in r.json()["error"]
        r = c.post("/api/edits", json={"edits": [POLY] * 4})
        assert r.status_code == 413 and "4 edits" in r.json()["error"]
        pts = [[0.1 * i, 0.1] for i in range(11)]
        r = c.post(
            "/api/edits", json={"edits": [{"op": "stroke", "action": "occupy", "points": pts}]}
        )
        assert r.status_code == 413 and "points" in r.json()["error"]

        def chunks() -> Any:
            for _ in range(10):
                yield b" " * 500

        r = c.post("/api/edits", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413


def test_robot_map_upload_yaml_image_and_occupancy_grid(
    client: TestClient, session: Session, tmp_path: Path
) -> None:
    d = room()
    d[30, 40] = 100
    y = write_map(tmp_path / "new.yaml", d, SPEC)
    doc = yaml.safe_load(y.read_text())
    doc["image"] = "../../../../etc/passwd"  # ignored: the uploaded image is used
    files = {
        "yaml": ("map.yaml", yaml.safe_dump(doc).encode()),
        "image": ("../new.pgm", (tmp_path / "new.pgm").read_bytes()),
    }
    r = client.post("/api/robot/map", files=files)
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(session.layer("robot"), d)
    # OccupancyGrid JSON, ROS 1 spelling, a grown map
    grid = {
        "header": {"seq": 1, "stamp": {"secs": 1, "nsecs": 0}, "frame_id": "map"},
        "info": {
            "resolution": 0.05,
            "width": 100,
            "height": 60,
            "origin": {
                "position": {"x": -1.0, "y": -0.5, "z": 0},
                "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
            },
        },
        "data": [0] * 6000,
    }
    r = client.post("/api/robot/map", json=grid)
    assert r.status_code == 200, r.text
    assert r.json()["spec"]["width"] == 100 and session.spec.width == 100
    bad = {**grid, "data": [0] * 5999}
    r = client.post("/api/robot/map", json=bad)
    assert r.status_code == 422 and "map.data" in r.json()["error"]
    r = client.post(
        "/api/robot/map",
        files={"yaml": ("m.yaml", b"resolution: [oops"), "image": ("m.pgm", b"P5 1 1 255\n\x00")},
    )
    assert r.status_code == 422 and "YAML" in r.json()["error"]
    r = client.post(
        "/api/robot/map", files={"yaml": ("m.yaml", b"resolution: 0.05"), "image": ("m.exe", b"xx")}
    )
    assert r.status_code == 415
    r = client.post(
        "/api/robot/map",
        files={
            "yaml": ("m.yaml", b"resolution: 0.05\norigin: [0,0,0]"),
            "image": ("m.pgm", b"not an image"),
        },
    )
    assert r.status_code == 422


def test_poses_plan_objects_export(client: TestClient, session: Session) -> None:
    assert client.post("/api/robot/pose", json={"x": 0.2, "y": 0.2, "yaw": 0.5}).status_code == 200
    assert session.robot_pose is not None and math.isclose(session.robot_pose.yaw, 0.5)
    r = client.post(
        "/api/robot/pose",
        content=b'{"x": 1e999, "y": 0, "yaw": 0}',
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422 and "'x'" in r.json()["error"]
    r = client.post(
        "/api/robot/pose",
        content=b'{"x": NaN, "y": 0, "yaw": 0}',
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422 and "NaN" in r.json()["error"]
    assert client.post("/api/robot/pose", json={"x": 1, "y": 2}).status_code == 422
    info = client.get("/api/map").json()
    assert info["robot_pose"]["x"] == pytest.approx(0.2)
    plan = client.post("/api/plan", json={"goal": [2.0, 2.0]})
    assert plan.status_code == 200, plan.text
    pts = plan.json()["path"]
    assert pts[0] == pytest.approx([0.2, 0.2], abs=0.05) and plan.json()["length_m"] > 2
    r = client.post("/api/plan", json={"goal": [2.5, 2.0]})  # the unknown strip
    assert r.status_code == 409 and "not traversable" in r.json()["error"]
    assert client.post("/api/plan", json={"goal": [99.0, 99.0]}).status_code == 409
    assert client.post("/api/plan", json={"goal": "here"}).status_code == 422
    session.set_objects(
        [
            {
                "id": "t1",
                "class_name": "table",
                "polygon": [[1.5, 1.5], [2.0, 1.5], [2.0, 2.0], [1.5, 2.0]],
            }
        ]
    )
    geo = client.get("/api/objects").json()
    (f,) = geo["features"]
    assert f["properties"]["label"] == "table" and f["geometry"]["type"] == "Polygon"
    assert f["geometry"]["coordinates"][0][0] == f["geometry"]["coordinates"][0][-1]
    client.post("/api/edits", json={"edits": [POLY]})
    z = zipfile.ZipFile(io.BytesIO(client.get("/api/export").content))
    names = set(z.namelist())
    # the nav2 bundle `augmap merge` writes too, with the same names, and the session's inputs
    assert {
        "robot.yaml",
        "robot.pgm",
        "hmd.yaml",
        "augmented.yaml",
        "augmented.pgm",
        "costmap.yaml",
        "costmap.png",
        "keepout.yaml",
        "keepout_filter_info.yaml",
        "merged.png",
        "provenance.png",
        "costmap_view.png",
        "stats.json",
        "objects.geojson",
        "edits.json",
    } <= names
    assert json.loads(z.read("objects.geojson"))["features"][0]["id"] == "t1"
    assert len(json.loads(z.read("edits.json"))["edits"]) == 1
    assert "image: augmented.pgm" in z.read("augmented.yaml").decode()
    assert json.loads(z.read("stats.json"))["keepout_cells"] == 0


def test_token_protects_writes_only(session: Session) -> None:
    with make_client(session, token="s3cret") as c:
        assert c.get("/api/map").status_code == 200
        r = c.post("/api/edits", json={"edits": [POLY]})
        assert r.status_code == 401 and "token" in r.json()["error"]
        assert c.post("/api/undo").status_code == 401
        assert (
            c.post(
                "/api/edits", json={"edits": [POLY]}, headers={"Authorization": "Bearer wrong"}
            ).status_code
            == 401
        )
        assert (
            c.post(
                "/api/edits", json={"edits": [POLY]}, headers={"Authorization": "Bearer s3cret"}
            ).status_code
            == 200
        )
        assert c.post("/api/edits?token=s3cret", json={"edits": [POLY]}).status_code == 200


def test_ws_deltas_and_catch_up(client: TestClient, session: Session) -> None:
    with client.websocket_connect("/ws") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["version"] == session.version
        assert hello["instance"] == session.instance == client.get("/api/map").json()["instance"]
        v0 = hello["version"]
        client.post("/api/edits", json={"edits": [POLY]})
        while (f := ws.receive_json())["type"] != "change":
            pass
        # one frame for the whole update: every layer it changed, and the edit-log flag
        assert f["version"] == v0 + 1 and f["edits"] is True
        seen = {d["layer"]: d for d in f["deltas"]}
        assert {"edits", "keepout", "augmented", "costmap"} <= set(seen)
        aug = seen["augmented"]
        ix0, iy0, ix1, iy1 = aug["window"]
        part = np.frombuffer(base64.b64decode(aug["data"]), np.int8).reshape(iy1 - iy0, ix1 - ix0)
        np.testing.assert_array_equal(part, session.layer("augmented")[iy0:iy1, ix0:ix1])
        assert seen["costmap"]["dtype"] == "uint8"
        ws.send_text(json.dumps({"type": "ping", "t": 5}))
        while (f := ws.receive_json())["type"] != "pong":
            pass
        assert f["t"] == 5
    # a client that was at v0 catches up with the union of what changed since
    client.post("/api/edits", json={"edits": [{**POLY, "points": [[2, 2], [2.5, 2], [2.5, 2.5]]}]})
    with client.websocket_connect(f"/ws?since={v0}") as ws:
        hello = ws.receive_json()
        assert hello["since"] == v0 and hello["version"] == session.version
        f = ws.receive_json()
        assert f["type"] == "change" and f["catch_up"] and f["version"] == session.version
        deltas = {d["layer"]: d for d in f["deltas"]}
        assert {"augmented", "edits"} <= set(deltas)
        w = deltas["augmented"]["window"]
        assert w[0] <= cell(0.6, 0.6)[1] and w[2] > cell(2.4, 2.4)[1]
    with client.websocket_connect("/ws?since=999999") as ws:
        ws.receive_json()
        assert ws.receive_json()["type"] == "reset"


def test_hmd_mesh_alignment_and_sweep(client: TestClient, session: Session, tmp_path: Path) -> None:
    import trimesh

    # a 4 m x 3 m room with a box (a table-like block) at x in [1.6, 2.0], y in [1.0, 1.4]
    floor = trimesh.creation.box((4.0, 3.0, 0.02))
    floor.apply_translation((1.0, 1.0, -0.01))
    block = trimesh.creation.box((0.4, 0.4, 0.8))
    block.apply_translation((1.8, 1.2, 0.4))
    mesh = trimesh.util.concatenate([floor, block])
    obj = tmp_path / "room.obj"
    mesh.export(obj)
    r = client.post("/api/hmd/mesh", files={"mesh": ("../../room.obj", obj.read_bytes())})
    assert r.status_code == 200, r.text
    assert r.json()["mesh"]["faces"] == 24
    r = client.post("/api/hmd/mesh", files={"mesh": ("room.exe", b"MZ")})
    assert r.status_code == 415
    r = client.post("/api/hmd/mesh", files={"mesh": ("bad.obj", b"v 0 0\nf 1 2 3\n")})
    assert r.status_code == 422
    # not aligned yet: the pose moves the wearer but maps nothing
    p = {"x": 0.5, "y": 1.2, "yaw": 0.0, "z": 1.6}
    r = client.post("/api/hmd/pose", json=p).json()
    assert r["mapped"] is False and "not_mapped" in r
    assert (
        client.post("/api/alignment", json={"manual": {"x": 0, "y": 0, "yaw": 0}}).json()["state"]
        == "tracking"
    )
    before = session.layer("hmd")
    r = client.post("/api/hmd/pose", json=p).json()
    assert r["mapped"] is True
    hmd = session.layer("hmd")
    assert (hmd != before).any()
    iy, ix = cell(1.65, 1.2)
    assert hmd[iy, ix] > 50  # the block's near face
    assert client.get("/api/map").json()["hmd_pose"]["z"] == pytest.approx(1.6)
    assert client.post("/api/alignment", json={"lost": "tracking lost"}).json()["state"] == "lost"
    assert (
        client.post("/api/alignment", json={"marker_in_hmd": [[1, 0], [0, 1]]}).status_code == 422
    )
    assert client.post("/api/alignment", json={"bogus": 1}).status_code == 422


def test_dynamic_obstacles_expire_while_idle(client: TestClient, session: Session) -> None:
    import time

    iy, ix = cell(1.5, 1.5)
    session.set_dynamic(np.array([[1.5, 1.5]]), ttl=0.3)
    assert layer(client, "dynamic")[iy, ix] == 100
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        t0 = time.monotonic()
        while True:  # the server's expiry task removes them and streams the change
            f = ws.receive_json()
            if f["type"] == "change" and any(d["layer"] == "dynamic" for d in f["deltas"]):
                break
        assert time.monotonic() - t0 < 3
    assert session.layer("dynamic")[iy, ix] == -1


def test_rosbridge_writes_need_the_token_query_parameter(session: Session) -> None:
    e = json.dumps({"op": "cells", "action": "occupy", "points": [[1.025, 1.025]]})
    pub = {"op": "publish", "topic": "/augmap/edits", "msg": {"data": e}}
    with make_client(session, token="tok") as c:
        v = session.version
        with c.websocket_connect("/rosbridge") as ws:
            ws.send_text(json.dumps({"op": "set_level", "level": "error"}))
            ws.send_text(json.dumps(pub))
            st = ws.receive_json()
            assert st["op"] == "status" and "token" in st["msg"]
            ws.send_text(json.dumps({"op": "call_service", "id": "u", "service": "/augmap/undo"}))
            r = ws.receive_json()
            assert r["result"] is False and "token" in r["values"]
        assert session.version == v
        with c.websocket_connect("/rosbridge?token=tok") as ws:
            ws.send_text(json.dumps({"op": "subscribe", "topic": "/augmap/edits"}))
            ws.send_text(json.dumps(pub))
            assert ws.receive_json()["msg"]["data"] == e  # accepted, echoed to subscribers
        assert session.version > v


def test_upload_limits(session: Session) -> None:
    with make_client(session, max_upload_bytes=1000) as c:
        r = c.post("/api/hmd/mesh", files={"mesh": ("room.obj", b"v 0 0 0\n" * 500)})
        assert r.status_code == 413 and "limit" in r.json()["error"]
        r = c.post("/api/hmd/mesh?name=room.obj", content=b"v 0 0 0\n" * 500)
        assert r.status_code == 413
        r = c.post(
            "/api/robot/map",
            files={"yaml": ("m.yaml", b"resolution: 0.05"), "image": ("m.pgm", bytes(5000))},
        )
        assert r.status_code == 413


def test_cli_refuses_a_public_host_without_token(tmp_path: Path) -> None:
    import subprocess
    import sys

    from augmap.server.cli import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    assert not is_loopback("example.org")
    r = subprocess.run(
        [sys.executable, "-m", "augmap.cli", "serve", "--host", "0.0.0.0"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
    )
    assert r.returncode == 2 and "--token" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "augmap.cli", "serve", "--size", "big"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 2 and "--size" in r.stderr


def test_rosbridge_client_publishes_the_robot_map(client: TestClient, session: Session) -> None:
    d = room()
    d[10:12, 10:12] = 100
    grid = {
        "info": {
            "resolution": 0.05,
            "width": 80,
            "height": 60,
            "origin": {"position": {"x": -1.0, "y": -0.5}},
        },
        "data": d.reshape(-1).tolist(),
    }
    with client.websocket_connect("/rosbridge") as a, client.websocket_connect("/rosbridge") as b:
        b.send_text(
            json.dumps(
                {
                    "op": "subscribe",
                    "id": "m",
                    "topic": "/map",
                    "type": "nav_msgs/msg/OccupancyGrid",
                }
            )
        )
        first = b.receive_json()
        assert first["msg"]["data"][10 * 80 + 10] == 0
        a.send_text(json.dumps({"op": "publish", "topic": "/map", "msg": grid}))
        m = b.receive_json()["msg"]
        assert m["data"][10 * 80 + 10] == 100 and m["header"]["frame_id"] == "map"
    np.testing.assert_array_equal(session.layer("robot"), d)
    assert session.layer("augmented")[10, 10] == 100
