"""A robot that runs its own SLAM: its latched ``/map`` becomes the session's robot layer, over a
Zenoh peer link and through a Zenoh router with every side in client mode."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from .conftest import ServeProcess, free_port, spawn

# what zenoh_peer.py's ``latched`` role publishes on /map (4 x 3 cells at 0.1 m)
PEER_MAP = np.array([[-1, 0, 100, 50], [0, 0, 0, 0], [100, 100, -1, -1]], dtype=np.int8)


def _robot_layer(url: str, timeout: float = 60.0) -> dict:
    """The session's robot layer once it holds the robot's map (the first that is not empty)."""
    end = time.monotonic() + timeout
    last: dict = {}
    while time.monotonic() < end:
        last = httpx.get(url + "/api/layers/robot.json", timeout=10).json()
        if last["spec"]["width"] == PEER_MAP.shape[1] and any(v != -1 for v in last["data"]):
            return last
        time.sleep(0.2)
    raise AssertionError(f"the robot map never reached the session: {last.get('spec')}")


def _check(layer: dict) -> None:
    spec = layer["spec"]
    assert (spec["width"], spec["height"]) == (4, 3)
    assert spec["resolution"] == pytest.approx(0.1)
    data = np.asarray(layer["data"], dtype=np.int8).reshape(3, 4)
    assert np.array_equal(data, PEER_MAP)


@pytest.mark.parametrize("keys", ["bridge", "rmw_zenoh"])
def test_robot_map_topic_over_a_peer(tmp_path: Path, endpoint: str, procs: list, keys: str) -> None:
    peer = spawn("latched", endpoint, keys)
    procs.append(peer)
    assert peer.stdout is not None and peer.stdout.readline().startswith("ready")
    serve = ServeProcess(
        ["--zenoh", "--zenoh-connect", endpoint, "--ros-keys", keys, "--robot-map-topic", "/map"],
        tmp_path,
    )
    try:
        _check(_robot_layer(serve.url))
    finally:
        stats = serve.stop()
    assert stats["outputs"]["robot_maps_in"] >= 1 and stats["outputs"]["robot_map_errors"] == 0


def test_session_and_robot_as_clients_of_a_router(tmp_path: Path, procs: list) -> None:
    """Zenoh client mode: the robot's latched map reaches the session only through the router."""
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = spawn("router", router_ep)
    procs.append(router)
    assert router.stdout is not None and router.stdout.readline().startswith("ready")
    robot = spawn("latched-client", router_ep, "bridge")
    procs.append(robot)
    assert robot.stdout is not None and robot.stdout.readline().startswith("ready")
    serve = ServeProcess(
        ["--zenoh", "--zenoh-mode", "client", "--zenoh-connect", router_ep,
         "--robot-map-topic", "/map"],
        tmp_path,
    )  # fmt: skip
    try:
        _check(_robot_layer(serve.url))
    finally:
        stats = serve.stop()
    assert stats["outputs"]["robot_maps_in"] >= 1


def test_client_mode_without_a_router_is_refused(tmp_path: Path) -> None:
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "augmap.cli", "serve", "--zenoh", "--zenoh-mode", "client",
         "--robot-map-topic", "/map", "--port", str(free_port())],
        check=False, capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.count("error:") == 1 and "router" in r.stderr and "Traceback" not in r.stderr
