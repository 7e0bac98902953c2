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
