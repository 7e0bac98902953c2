"""The rosbridge client against the project's own rosbridge hub (a separate process): frames as
roslibpy sends them, reconnect with back-off, nothing accepted during a drop lost."""

from __future__ import annotations

import contextlib
import json
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.link import msgs
from augmap.link.rosbridge_client import RosbridgeClient, cdr_to_json, json_to_cdr

from .conftest import (
    HERE,
    RecordingProxy,
    ServeProcess,
    free_port,
    ros2_bag_prefix,
    spawn_robot_hub,
)

ID_RE = {
    "advertise": re.compile(r"^advertise:/[\w/]+:\d+$"),
    "publish": re.compile(r"^publish:/[\w/]+:\d+$"),
    "subscribe": re.compile(r"^subscribe:/[\w/]+:\d+$"),
}


def test_json_round_trip_and_dialects() -> None:
    spec = GridSpec(0.1, 3, 2)
    cdr = msgs.occupancy_grid(np.array([[0, 100, -1], [1, 2, 3]], np.int8), spec, 5.5)
    j = cdr_to_json(cdr, msgs.OCCUPANCY_GRID)
    assert j["data"] == [0, 100, -1, 1, 2, 3]  # int8[] is a list, never base64
    assert j["header"]["stamp"] == {"sec": 5, "nanosec": 500_000_000}
    assert json_to_cdr(j, msgs.OCCUPANCY_GRID) == cdr
    # ROS 1 time spelling and seq accepted on input; missing fields take defaults
    j["header"] = {"seq": 3, "stamp": {"secs": 5, "nsecs": 500_000_000}, "frame_id": "map"}
    assert json_to_cdr(j, msgs.OCCUPANCY_GRID) == cdr
    pose = msgs.deserialize(json_to_cdr({}, msgs.POSE_STAMPED), msgs.POSE_STAMPED)
    assert pose.pose.orientation.w == 1.0
    with pytest.raises(InputError, match=r"msg.info.width: expected a number"):
        json_to_cdr({"info": {"width": "3"}}, msgs.OCCUPANCY_GRID)
    with pytest.raises(InputError, match="unknown field"):
        json_to_cdr({"nope": 1}, msgs.STRING)
    with pytest.raises(InputError, match="out of range"):
        json_to_cdr({"data": [300]}, msgs.OCCUPANCY_GRID)
    scan = json_to_cdr({"ranges": [1.0, None, 2.5]}, msgs.LASER_SCAN)
    assert np.isnan(msgs.deserialize(scan, msgs.LASER_SCAN).ranges[1])


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | st.text(max_size=8),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=12), c, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([msgs.LASER_SCAN, msgs.ODOMETRY, msgs.TF_MESSAGE, msgs.OCCUPANCY_GRID]),
    st.dictionaries(
        st.sampled_from(
            ["header", "data", "info", "ranges", "transforms", "pose", "x", "angle_min"]
        ),
        json_values,
        max_size=4,
    ),
)
def test_json_fuzz(msgtype: str, obj: dict[str, Any]) -> None:
    with contextlib.suppress(InputError):
        json_to_cdr(obj, msgtype)


def _check_frame(f: dict[str, Any]) -> None:
    """A client frame as the rosbridge v2 protocol (and roslibpy) has it."""
    op = f["op"]
    assert op in ("advertise", "unadvertise", "publish", "subscribe", "unsubscribe"), f
    assert isinstance(f["topic"], str) and f["topic"].startswith("/")
    if op in ID_RE:
        assert isinstance(f["id"], str) and ID_RE[op].match(f["id"]), f
    if op == "advertise":
        assert re.match(r"^\w+/msg/\w+$", f["type"]) and isinstance(f["latch"], bool)
        assert isinstance(f["queue_size"], int)
    if op == "subscribe":
        assert f["compression"] == "none"
        assert isinstance(f["throttle_rate"], int) and isinstance(f["queue_length"], int)
    if op == "publish":
        assert isinstance(f["msg"], dict) and isinstance(f["latch"], bool)


def _shape(f: dict[str, Any]) -> tuple[str, frozenset[str], tuple[tuple[str, str], ...]]:
    keys = frozenset(f)
    types = tuple(sorted((k, type(v).__name__) for k, v in f.items() if k != "msg"))
    return f["op"], keys, types


@pytest.mark.slow
def test_frames_reconnect_nothing_lost(tmp_path: Path, procs: list) -> None:
    port = free_port()
    procs.append(spawn_robot_hub(port))
    proxy = RecordingProxy(f"ws://127.0.0.1:{port}")
    try:
        # roslibpy's frames through the same proxy, for comparison
        out = subprocess.run(
            [sys.executable, str(HERE / "roslibpy_frames.py"), str(proxy.port)],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        theirs = list(proxy.frames)
        assert {f["op"] for f in theirs} >= {"advertise", "publish", "subscribe", "unsubscribe"}
        proxy.frames.clear()

        got: list[Pose2] = []
        ev = threading.Condition()

        def on_pose(topic: str, data: bytes) -> None:
            m = msgs.deserialize(data, msgs.POSE_STAMPED)
            with ev:
                got.append(Pose2(m.pose.position.x, m.pose.position.y, 0.0))
                ev.notify_all()

        def wait_for(n: int, timeout: float = 20.0) -> bool:
            with ev:
                return ev.wait_for(lambda: len(got) >= n, timeout)

        client = RosbridgeClient(proxy.url, backoff=0.2, max_backoff=1.0)
        client.start()
        try:
            assert client.wait_connected(20)
            client.subscribe("/link_test/pose", msgs.POSE_STAMPED, on_pose)
            pub = client.advertise("/link_test/pose", msgs.POSE_STAMPED, latched=False)
            time.sleep(0.5)
            pub.put(msgs.pose_stamped(Pose2(1.0, 0.0, 0.0), "map", 1.0))
            assert wait_for(1), "the hub did not relay our own publish back"
            proxy.drop(1.5)
            deadline = time.monotonic() + 5
            while client.connected and time.monotonic() < deadline:
                time.sleep(0.01)
            assert not client.connected
            for x in (2.0, 3.0, 4.0):  # accepted while the robot is unreachable
                pub.put(msgs.pose_stamped(Pose2(x, 0.0, 0.0), "map", x))
            assert client.wait_connected(20), "no reconnect"
            with ev:
                ev.wait_for(lambda: any(p.x == 4.0 for p in got), 20)
            xs = [p.x for p in got]
            # at-least-once: a frame sent just before the drop may come twice, none is missing
            assert [x for x in xs if x > 1.0] == [2.0, 3.0, 4.0], xs
            assert xs[0] == 1.0 and set(xs) == {1.0, 2.0, 3.0, 4.0}
            assert client.stats.drops == 1 and client.stats.connects == 2
            assert proxy.connections >= 3  # roslibpy's, ours, ours again
        finally:
            client.close()
        ours = list(proxy.frames)
        for f in ours:
            _check_frame(f)
        # every op we send has roslibpy's fields with roslibpy's value types
        theirs_by_op = {_shape(f)[0]: _shape(f) for f in theirs}
        for f in ours:
            op, keys, types = _shape(f)
            if op in theirs_by_op:
                assert keys == theirs_by_op[op][1], (f, theirs_by_op[op])
                assert types == theirs_by_op[op][2], (f, theirs_by_op[op])
        # after the reconnect the subscription and advert were sent again, with new ids
        subs = [f for f in ours if f["op"] == "subscribe"]
        advs = [f for f in ours if f["op"] == "advertise"]
        assert len(subs) == 2 and len(advs) == 2 and subs[0]["id"] != subs[1]["id"]
    finally:
        proxy.close()


class WsListener:
    """A raw websocket rosbridge client (no augmap code) on the robot's server."""

    def __init__(self, url: str, topics: dict[str, str]) -> None:
        import asyncio

        self.got: dict[str, list[dict[str, Any]]] = {t: [] for t in topics}
        self.lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._stop = False
        self._thread = threading.Thread(
            target=self._loop.run_until_complete, args=(self._run(url, topics),), daemon=True
        )
        self._thread.start()

    async def _run(self, url: str, topics: dict[str, str]) -> None:
        import asyncio

        import websockets

        async with websockets.connect(url, max_size=None) as ws:
            for i, (t, typ) in enumerate(topics.items()):
                await ws.send(
                    json.dumps(
                        {"op": "subscribe", "id": f"subscribe:{t}:{i}", "topic": t, "type": typ}
                    )
                )
            while not self._stop:
                try:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 0.2))
                except TimeoutError:
                    continue
                if m.get("op") == "publish" and m["topic"] in self.got:
                    with self.lock:
                        self.got[m["topic"]].append(m["msg"])

    def wait(self, pred: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if pred():
                    return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._stop = True
        self._thread.join(5)
        self._loop.close()


@pytest.mark.slow
def test_replay_rosbridge_to_serve_slam(
    tmp_path: Path, dataset: Callable[..., Path], procs: list
) -> None:
    scans = 150
    src = dataset("slam", "bags", "intel.clf2bag.bag")
    bag = tmp_path / "prefix"
    ros2_bag_prefix(src, bag, scans)
    port = free_port()
    procs.append(spawn_robot_hub(port))
    robot = f"ws://127.0.0.1:{port}"
    serve = ServeProcess(["--rosbridge-client", robot, "--slam", "--map-period", "0.5"], tmp_path)
    lis = WsListener(
        robot,
        {
            "/augmented_map": "nav_msgs/msg/OccupancyGrid",
            "/costmap_filter_info": "nav2_msgs/msg/CostmapFilterInfo",
            "/map": "nav_msgs/msg/OccupancyGrid",
            "/augmap/link_status": "std_msgs/msg/String",
        },
    )
    try:
        assert lis.wait(lambda: bool(lis.got["/costmap_filter_info"]), 60), serve.log.read_text()
        rep = subprocess.run(
            [sys.executable, "-m", "augmap.cli", "replay", str(bag), "--rosbridge", robot,
             "--rate", "10", "--quiet"],
            capture_output=True, text=True, timeout=300, check=False,
        )  # fmt: skip
        assert rep.returncode == 0, rep.stderr[-2000:]
        assert json.loads(rep.stdout.strip().splitlines()[-1])["per_topic"]["/scan"] == scans

        # the session tells on /augmap/link_status when every scan is mapped
        def mapped() -> bool:
            st = lis.got["/augmap/link_status"]
            return bool(st) and json.loads(st[-1]["data"]).get("scans_mapped", 0) >= scans

        assert lis.wait(mapped, 240), (lis.got["/augmap/link_status"][-1:], serve.log.read_text())
        # (the session's client counters, drops included, are in the stats file after stop)
        time.sleep(3.0)  # the map including the last scans
    finally:
        stats = serve.stop()
        lis.close()
    assert stats["transport"]["drops"] == 0, stats["transport"]
    ing = stats["ingest"]
    # every scan mapped once; a scan the hub delivered twice (a resend) is counted as a duplicate
    assert ing["released"] == scans and stats["slam"]["processed"] == scans, (
        json.dumps(stats.get("transport")),
        ing,
    )
    assert ing["received"] == scans + ing["duplicate"], ing
    info = lis.got["/costmap_filter_info"][-1]
    assert info["type"] == 0 and info["filter_mask_topic"] == "/keepout_filter_mask"
    aug = lis.got["/augmented_map"][-1]
    data = np.asarray(aug["data"])
    assert data.size == aug["info"]["width"] * aug["info"]["height"] > 10_000
    assert (data == 100).sum() > 30 and (data == 0).sum() > 2000  # walls, free space
    # the same message through rosbags: JSON -> CDR -> rosbags' decoder
    m = msgs.deserialize(json_to_cdr(aug, msgs.OCCUPANCY_GRID), msgs.OCCUPANCY_GRID)
    assert m.info.width == aug["info"]["width"]
