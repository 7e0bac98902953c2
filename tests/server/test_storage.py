"""`augmap serve` on a disk that fills up or is read-only: 507/503 with a reason on every path."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect as ws_connect

from ..smalldisk import fill, remount, small_disk
from .conftest import ServerProcess


def rect(i: int) -> dict[str, Any]:
    x = -0.9 + 0.001 * (i % 2000)
    return {"op": "rectangle", "action": "occupy", "points": [[x, 0.2], [x + 0.05, 0.3]]}


@pytest.mark.slow
def test_full_disk_answers_507_everywhere_and_resumes(tmp_path: Path, map_yaml: Path) -> None:
    with small_disk(tmp_path / "disk", 1536) as disk:
        db = disk / "live.sqlite"
        sp = ServerProcess(["--map", str(map_yaml), "--db", str(db)], tmp_path)
        acked: list[int] = []
        try:
            with httpx.Client(base_url=sp.url, timeout=30) as c:
                for i in range(5):
                    acked += c.post("/api/edits", json={"edits": [rect(i)]}).json()["ids"]
                filler = fill(disk)
                status = 200
                for i in range(5, 3000):
                    r = c.post("/api/edits", json={"edits": [rect(i)]})
                    status = r.status_code
                    if status != 200:
                        break
                    acked += r.json()["ids"]
                assert status == 507, r.text
                body = r.json()
                assert body["storage"] == "full" and "disk" in body["error"]
                for _ in range(5):  # refused again, without a log line each time
                    assert c.post("/api/edits", json={"edits": [rect(1)]}).status_code == 507
                assert c.post("/api/undo").status_code == 507
                h = c.get("/healthz").json()
                assert h["status"] == "ok" and h["storage"]["state"] == "full", h
                assert c.get("/api/layers/augmented.json").status_code == 200  # reads work
                # /ws and rosbridge answer the same way
                with ws_connect(sp.ws_url + "/ws") as ws:
                    json.loads(ws.recv(10))
                    ws.send(json.dumps({"type": "edits", "id": 1, "edits": [rect(7)]}))
                    f = json.loads(ws.recv(30))
                    while f.get("id") != 1:
                        f = json.loads(ws.recv(30))
                    assert f["type"] == "error" and f["status"] == 507 and "full" in f["error"]
                with ws_connect(sp.ws_url + "/rosbridge") as rb:
                    rb.send(json.dumps({"op": "set_level", "level": "error"}))
                    rb.send(
                        json.dumps(
                            {
                                "op": "publish",
                                "id": "e",
                                "topic": "/augmap/edits",
                                "msg": {"data": json.dumps(rect(9))},
                            }
                        )
                    )
                    st = json.loads(rb.recv(30))
                    assert st["op"] == "status" and "full" in st["msg"], st
                    rb.send(
                        json.dumps({"op": "call_service", "id": "u", "service": "/augmap/undo"})
                    )
                    resp = json.loads(rb.recv(30))
                    assert resp["result"] is False and "full" in str(resp["values"])
                filler.unlink()  # space returns
                r = c.post("/api/edits", json={"edits": [rect(11)]})
                assert r.status_code == 200, r.text
                acked += r.json()["ids"]
                assert c.get("/healthz").json()["storage"]["state"] == "ok"
                n_edits = len(c.get("/api/edits").json()["edits"])
        finally:
            sp.stop()
        log = sp.log.read_text()
        assert log.count("writes refused") == 1, log[-3000:]
        assert "writes resumed" in log and "Traceback" not in log
        sp2 = ServerProcess(["--db", str(db)], tmp_path)  # nothing acknowledged was lost
        try:
            edits = httpx.get(sp2.url + "/api/edits").json()["edits"]
            assert len(edits) == n_edits and set(acked) <= {e["id"] for e in edits}
        finally:
            sp2.stop()


@pytest.mark.slow
def test_read_only_database_answers_503(tmp_path: Path, map_yaml: Path) -> None:
    with small_disk(tmp_path / "disk", 2048) as disk:
        db = disk / "live.sqlite"
        sp = ServerProcess(["--map", str(map_yaml), "--db", str(db)], tmp_path)
        try:
            assert httpx.post(sp.url + "/api/edits", json={"edits": [rect(1)]}).status_code == 200
        finally:
            sp.stop()
        remount(disk, "ro")
        try:
            sp = ServerProcess(["--db", str(db)], tmp_path)
            try:
                with httpx.Client(base_url=sp.url, timeout=30) as c:
                    assert len(c.get("/api/edits").json()["edits"]) == 1
                    r = c.post("/api/edits", json={"edits": [rect(2)]})
                    assert r.status_code == 503 and r.json()["storage"] == "read-only", r.text
                    assert "read-only" in r.json()["error"]
                    h = c.get("/healthz").json()["storage"]
                    assert h["state"] == "read-only"
                    pose = {"x": 0.5, "y": 0.5, "yaw": 0.0}  # live state is not stored
                    assert c.post("/api/robot/pose", json=pose).status_code == 200
            finally:
                sp.stop()
        finally:
            remount(disk, "rw")
        assert "Traceback" not in sp.log.read_text()
