"""Fleet tests: ``augmap serve --zenoh`` and agents as separate processes on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.link.conftest import ServeProcess, free_port

__all__ = ["Agents", "ServeProcess", "ZenohClient", "free_port", "layer"]


class Agents:
    """``augmap agent ...`` processes, killed at the end of the test."""

    def __init__(self, cwd: Path) -> None:
        self.cwd = cwd
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self._logs: list[Any] = []

    def start(self, name: str, *args: str) -> subprocess.Popen[str]:
        log = (self.cwd / f"agent-{name}.log").open("w")
        self._logs.append(log)
        p = subprocess.Popen(
            [sys.executable, "-m", "augmap.cli", "agent", *args, "--quiet"],
            cwd=self.cwd,
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
            env=dict(os.environ),
        )
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        return (self.cwd / f"agent-{name}.log").read_text()[-3000:]

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
            p.wait(10)
        for f in self._logs:
            f.close()


@pytest.fixture
def agents(tmp_path: Path) -> Iterator[Agents]:
    a = Agents(tmp_path)
    yield a
    a.close()


class ZenohClient:
    """The test's own Zenoh peer: queries the session's fleet status and commands."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        cfg = {"mode": "peer", "scouting": {"multicast": {"enabled": False}}}
        cfg["connect"] = {"endpoints": [endpoint]}
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))

    def get(self, key: str, timeout: float = 5.0) -> dict[str, Any] | None:
        for r in self.session.get(key, timeout=timeout):
            if r.ok is not None:
                return dict(json.loads(r.ok.payload.to_string()))
        return None

    def status(self) -> dict[str, dict[str, Any]]:
        st = self.get("fleet/session/status") or {"agents": []}
        return {f"{a['kind']}/{a['id']}": a for a in st["agents"]}

    def wait(self, pred: Callable[[dict[str, dict[str, Any]]], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                if pred(self.status()):
                    return True
            except Exception:
                pass
            time.sleep(0.2)
        return False

    def close(self) -> None:
        self.session.close()


def layer(url: str, name: str) -> np.ndarray:
    """A session layer over HTTP (int8, [iy, ix])."""
    import httpx

    d = httpx.get(f"{url}/api/layers/{name}.json", timeout=30).json()
    return np.asarray(d["data"], dtype=np.int8).reshape(d["spec"]["height"], d["spec"]["width"])
