from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def spawn(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ)
    return subprocess.Popen(
        [sys.executable, str(HERE / "zenoh_peer.py"), *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


@pytest.fixture
def procs() -> Iterator[list[subprocess.Popen[str]]]:
    ps: list[subprocess.Popen[str]] = []
    yield ps
    for p in ps:
        if p.poll() is None:
            p.kill()
        p.wait(10)
        for f in (p.stdin, p.stdout, p.stderr):
            if f is not None:
                f.close()


class ServeProcess:
    """``augmap serve`` with the robot link, in its own process on 127.0.0.1."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        import httpx

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = cwd / f"serve-{self.port}.log"
        self.stats = cwd / f"link-{self.port}.json"
        self._logf = self.log.open("w")
        cmd = [sys.executable, "-m", "augmap.cli", "serve", "--port", str(self.port)]
        cmd += ["--log-level", "warning", "--link-stats", str(self.stats), *args]
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdout=self._logf, stderr=subprocess.STDOUT)
        import time

        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            if self.proc.poll() is not None:
                raise RuntimeError(f"serve exited: {self.log.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"serve did not start: {self.log.read_text()[-3000:]}")

    def stop(self) -> dict:
        import json

        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._logf.close()
        if not self.stats.is_file():
            raise AssertionError(f"no link stats written: {self.log.read_text()[-3000:]}")
        return json.loads(self.stats.read_text())


def ros2_bag_prefix(src: Path, dst: Path, scans: int) -> int:
    """A ROS 2 bag (rosbags' writer and typestore only) of the first ``scans`` scans of a ROS 1
    bag with the odometry and TF between them; returns the number of messages written."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    n = seen = 0
    with AnyReader([src]) as reader, Writer(dst, version=8) as writer:
        conns = {}
        for c in reader.connections:
            conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=store)
        for c, t, raw in reader.messages():
            if c.topic == "/scan":
                seen += 1
                if seen > scans:
                    break
            msg = reader.deserialize(raw, c.msgtype)
            writer.write(conns[c.id], t, store.serialize_cdr(msg, c.msgtype))
            n += 1
    return n


class RecordingProxy:
    """A websocket proxy (its own thread) in front of a rosbridge server: records every frame a
    client sends, and can drop every connection and refuse new ones for a while."""

    def __init__(self, upstream: str) -> None:
        import asyncio
        import threading

        self.upstream = upstream
        self.port = free_port()
        self.url = f"ws://127.0.0.1:{self.port}"
        self.frames: list[dict] = []
        self.refuse_until = 0.0
        self.connections = 0
        self._conns: set = set()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._thread.start()
        self._ready.wait(10)

    def _main(self) -> None:
        import asyncio

        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        import asyncio
        import json
        import time

        import websockets

        def gate(connection, request):
            if time.monotonic() < self.refuse_until:  # the robot is unreachable
                from http import HTTPStatus

                return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE, "down\n")
            return None

        async def handler(ws) -> None:
            self.connections += 1
            self._conns.add(ws)
            try:
                async with websockets.connect(self.upstream, max_size=None) as up:

                    async def c2u() -> None:
                        async for m in ws:
                            self.frames.append(json.loads(m))
                            await up.send(m)

                    async def u2c() -> None:
                        async for m in up:
                            await ws.send(m)

                    _, pending = await asyncio.wait(
                        [asyncio.ensure_future(c2u()), asyncio.ensure_future(u2c())],
                        return_when=asyncio.FIRST_COMPLETED,
                    )
                    for p in pending:
                        p.cancel()
            except Exception:
                pass
            finally:
                self._conns.discard(ws)

        self._stop = asyncio.Event()
        async with websockets.serve(
            handler, "127.0.0.1", self.port, max_size=None, process_request=gate
        ):
            self._ready.set()
            await self._stop.wait()

    def drop(self, down_s: float) -> None:
        """Close every client connection now and refuse reconnects for ``down_s`` seconds."""
        import asyncio
        import time

        self.refuse_until = time.monotonic() + down_s

        async def close_all() -> None:
            for ws in list(self._conns):
                await ws.close(1001, "dropped")

        asyncio.run_coroutine_threadsafe(close_all(), self._loop).result(10)

    def close(self) -> None:
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)
        self._loop.close()


def spawn_robot_hub(port: int) -> subprocess.Popen[str]:
    import time

    p = subprocess.Popen(
        [sys.executable, str(HERE / "rosbridge_robot.py"), str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return p
        if p.poll() is not None:
            raise RuntimeError(p.stderr.read() if p.stderr else "robot hub exited")
        time.sleep(0.1)
    raise RuntimeError("robot hub did not start")
