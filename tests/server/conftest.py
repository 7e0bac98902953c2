"""Fixtures: a small real map, a real Session on SQLite, the app in-process, a server process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from augmap.grid.mapio import write_map
from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams
from augmap.server.app import ServerConfig, create_app
from augmap.session import Session

ROOT = Path(__file__).resolve().parents[2]
SPEC = GridSpec(0.05, 80, 60, (-1.0, -0.5, 0.0), "map")  # 4 m x 3 m


def room() -> np.ndarray:
    """A 4 m x 3 m room: free inside, walls of occupied cells, an unknown strip on the right."""
    d = np.zeros(SPEC.shape, dtype=np.int8)
    d[0, :] = d[-1, :] = 100
    d[:, 0] = d[:, -1] = 100
    d[:, 70:79] = -1
    return d


@pytest.fixture
def map_yaml(tmp_path: Path) -> Path:
    return write_map(tmp_path / "room.yaml", room(), SPEC)


@pytest.fixture
def session(tmp_path: Path) -> Iterator[Session]:
    s = Session(SPEC, db=tmp_path / "session.sqlite", costmap=CostmapParams(0.1, 0.3))
    s.set_robot_map(room(), SPEC)
    yield s
    s.close()


def make_client(session: Session, **cfg: object) -> TestClient:
    # the test client names itself "testserver" in Host (websockets always do)
    cfg.setdefault("allowed_hosts", ("testserver",))
    return TestClient(create_app(session, ServerConfig(**cfg)))  # type: ignore[arg-type]


@pytest.fixture
def client(session: Session) -> Iterator[TestClient]:
    with make_client(session) as c:
        yield c


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """``augmap serve`` in its own process on 127.0.0.1."""

    def __init__(self, args: list[str], cwd: Path, env: dict[str, str] | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}"
        self.log = cwd / f"server-{self.port}.log"
        cmd = [
            sys.executable,
            "-m",
            "augmap.cli",
            "serve",
            "--port",
            str(self.port),
            "--log-level",
            "warning",
            *args,
        ]
        self._logf = self.log.open("w")
        self.proc = subprocess.Popen(
            cmd,
            cwd=cwd,
            stdout=self._logf,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
        )
        self.wait_ready()

    def wait_ready(self, timeout: float = 60.0) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()[-2000:]}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"server did not start: {self.log.read_text()[-2000:]}")

    def kill9(self) -> None:
        self.proc.kill()
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._logf.close()


@pytest.fixture
def server(tmp_path: Path, map_yaml: Path) -> Iterator[ServerProcess]:
    sp = ServerProcess(
        [
            "--map",
            str(map_yaml),
            "--db",
            str(tmp_path / "live.sqlite"),
            "--robot-radius",
            "0.1",
            "--inflation-radius",
            "0.3",
        ],
        tmp_path,
    )
    yield sp
    sp.stop()
