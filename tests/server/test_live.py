"""Real servers on 127.0.0.1: a kill -9 after acknowledged edits, slow clients, roslibpy."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
import websockets

from augmap.grid.spec import GridSpec
from augmap.server.app import ServerConfig, create_app
from augmap.session import Session

from .conftest import ServerProcess, free_port


def edit(i: int) -> dict[str, Any]:
    x = -0.9 + 0.12 * (i % 30)
    y = 0.1 + 0.15 * (i // 30)
    return {
        "op": "rectangle",
        "action": "occupy" if i % 3 else "keepout",
        "points": [[x, y], [x + 0.06, y + 0.06]],
    }


@pytest.mark.slow
@pytest.mark.parametrize("sync", ["full", "normal"])
def test_kill9_after_acknowledged_edits_loses_nothing(
    tmp_path: Path, map_yaml: Path, sync: str
) -> None:
    db = tmp_path / "crash.sqlite"
    args = ["--map", str(map_yaml), "--db", str(db), "--sync", sync]
    sp = ServerProcess(args, tmp_path)
    acked: list[int] = []
    try:
        with httpx.Client(base_url=sp.url, timeout=10) as c:
            for i in range(40):
                r = c.post("/api/edits", json={"edits": [edit(i)], "author": f"u{i % 3}"})
                assert r.status_code == 200, r.text
                acked += r.json()["ids"]
            assert c.post("/api/undo", json={"author": "u1"}).status_code == 200
            last = c.post("/api/edits", json={"edits": [edit(41)]})
            acked += last.json()["ids"]
            before_edits = c.get("/api/edits").json()["edits"]
            before_aug = c.get("/api/layers/augmented.json").json()["data"]
            before_cost = c.get("/api/costmap").json()["data"]
        sp.kill9()  # no shutdown handler runs
    finally:
        sp.stop()
    assert sp.proc.returncode == -9
    # the database alone holds every acknowledged edit (opened directly, then by a new server)
    s = Session.open(db)
    try:
        assert [e["id"] for e in s.edits(include_undone=True)] == acked
        np.testing.assert_array_equal(s.layer("augmented").reshape(-1), before_aug)
    finally:
        s.close()
    sp2 = ServerProcess(["--db", str(db)], tmp_path)
    try:
        with httpx.Client(base_url=sp2.url, timeout=10) as c:
            assert c.get("/api/edits").json()["edits"] == before_edits
            assert c.get("/api/layers/augmented.json").json()["data"] == before_aug
            assert c.get("/api/costmap").json()["data"] == before_cost
    finally:
        sp2.stop()


class ThreadServer:
    """The app under uvicorn on a real 127.0.0.1 socket, in a thread of this process."""

    def __init__(self, session: Session, cfg: ServerConfig) -> None:
        self.port = free_port()
        self.app = create_app(session, cfg)
        config = uvicorn.Config(
            self.app,
            host="127.0.0.1",
            port=self.port,
            log_level="warning",
            ws_max_size=64 * 1024 * 1024,
            timeout_graceful_shutdown=2,
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        t0 = time.monotonic()
        while not self.server.started:
            if time.monotonic() - t0 > 20:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        self.url = f"http://127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(15)


@pytest.fixture
def big_server() -> Iterator[ThreadServer]:
    spec = GridSpec(0.05, 800, 800, (0.0, 0.0, 0.0))
    s = Session(spec)
    s.set_robot_map(np.zeros(spec.shape, dtype=np.int8), spec)
    ts = ThreadServer(s, ServerConfig(ws_queue=16, send_timeout=1.0, rosbridge_backlog=16))
    yield ts
    ts.stop()


def raw_ws(port: int, path: str) -> socket.socket:
    """A websocket client that completes the handshake and then never reads."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.sendall(
        (
            f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert b" 101 " in head.split(b"\r\n")[0]
    return sock


@pytest.mark.slow
def test_slow_clients_are_dropped_and_never_stall_the_others(big_server: ThreadServer) -> None:
    port = big_server.port
    slow_ws = raw_ws(port, "/ws")
    slow_rb = raw_ws(port, "/rosbridge")
    sub = {"op": "subscribe", "topic": "/augmented_map", "type": "nav_msgs/msg/OccupancyGrid"}
    payload = json.dumps(sub).encode()
    slow_rb.sendall(bytes([0x81, 0x80 | len(payload)]) + b"\0\0\0\0" + payload)  # masked, key 0

    async def fast_client() -> tuple[list[int], float]:
        versions: list[int] = []
        async with websockets.connect(f"ws://127.0.0.1:{port}/ws", max_size=None) as ws:
            hello = json.loads(await ws.recv())
            assert hello["type"] == "hello"
            async with httpx.AsyncClient(base_url=big_server.url, timeout=30) as c:
                t0 = time.monotonic()
                n = 12
                for i in range(n):
                    action = "occupy" if i % 2 == 0 else "free"
                    r = await c.post(
                        "/api/edits",
                        json={
                            "edits": [
                                {
                                    "op": "rectangle",
                                    "action": action,
                                    "points": [[0, 0], [39.9, 39.9]],
                                }
                            ]
                        },
                    )
                    assert r.status_code == 200
                    want = r.json()["version"]
                    while not versions or versions[-1] < want:
                        f = json.loads(await asyncio.wait_for(ws.recv(), 20))
                        if f["type"] == "change" and any(
                            d["layer"] == "augmented" for d in f["deltas"]
                        ):
                            versions.append(f["version"])
                return versions, time.monotonic() - t0

    versions, elapsed = asyncio.run(fast_client())
    assert len(versions) == 12 and versions == sorted(versions)  # every change, in order
    t0 = time.monotonic()  # a stalled send is noticed after send_timeout (1 s here)
    while (h := httpx.get(big_server.url + "/healthz").json())["dropped_slow_clients"] < 2:
        assert time.monotonic() - t0 < 10, h
        time.sleep(0.1)
    assert h["ws_clients"] == 0 and h["rosbridge_clients"] == 0
    assert elapsed < 60
    slow_ws.close()
    slow_rb.close()


@pytest.mark.slow
def test_roslibpy_client(server: ServerProcess) -> None:
    import roslibpy

    ros = roslibpy.Ros(host="127.0.0.1", port=server.port, is_secure=False)
    # roslibpy connects to ws://host:port (path /): the server speaks rosbridge there too
    ros.run(timeout=20)
    try:
        got: list[dict[str, Any]] = []
        topic = roslibpy.Topic(ros, "/augmented_map", "nav_msgs/OccupancyGrid")
        topic.subscribe(got.append)
        t0 = time.monotonic()
        while not got and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert got and len(got[0]["data"]) == 80 * 60
        edits = roslibpy.Topic(ros, "/augmap/edits", "std_msgs/String")
        e = {"op": "cells", "action": "occupy", "points": [[1.025, 1.025]]}
        edits.publish(roslibpy.Message({"data": json.dumps(e)}))
        while len(got) < 2 and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert got[-1]["data"][30 * 80 + 40] == 100
        res = roslibpy.Service(ros, "/augmap/undo", "std_srvs/Trigger").call(
            roslibpy.ServiceRequest({}), timeout=10
        )
        assert res["success"] is True
        with pytest.raises(roslibpy.core.ServiceException):
            roslibpy.Service(ros, "/nope", "std_srvs/Trigger").call(
                roslibpy.ServiceRequest({}), timeout=10
            )
    finally:
        ros.terminate()
