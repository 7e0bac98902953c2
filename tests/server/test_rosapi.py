"""rosapi over rosbridge, asked by the real roslibpy client of a real ``augmap serve``.

The client runs in its own process (roslibpy's event loop starts once per process and leaves its
socket to the interpreter's exit), and prints what each rosapi call answered as JSON.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from .conftest import ServerProcess

CLIENT = r"""
import json, sys, time
import roslibpy

port, token = int(sys.argv[1]), sys.argv[2]
ros = roslibpy.Ros(host="127.0.0.1", port=port, is_secure=False)
ros.run(timeout=20)
out = {}

def call(name, type_, args):
    try:
        service = roslibpy.Service(ros, name, type_)
        return dict(service.call(roslibpy.ServiceRequest(args), timeout=10))
    except roslibpy.core.ServiceException as e:
        return {"failed": str(e)}

out["get_topics"] = ros.get_topics()
out["topics"] = call("/rosapi/topics", "rosapi/Topics", {})
out["raw"] = call("/rosapi/topics_and_raw_types", "rosapi/TopicsAndRawTypes", {})
out["type_map"] = ros.get_topic_type("/augmented_map")
out["type_none"] = ros.get_topic_type("/no/such/topic")
out["for_type2"] = ros.get_topics_for_type("nav_msgs/msg/OccupancyGrid")
out["for_type1"] = ros.get_topics_for_type("nav_msgs/OccupancyGrid")
out["services"] = ros.get_services()
out["service_type"] = ros.get_service_type("/augmap/undo")
out["services_for_type"] = ros.get_services_for_type("std_srvs/srv/Trigger")
out["nodes"] = ros.get_nodes()
out["node_details"] = ros.get_node_details("/augmap_server")
out["time"] = call("/rosapi/get_time", "rosapi/GetTime", {})
out["bad_args"] = call("/rosapi/topic_type", "rosapi/TopicType", {"nope": 1})
out["undo"] = call("/augmap/undo", "std_srvs/Trigger", {})
# a topic this client advertises is listed with its type
chatter = roslibpy.Topic(ros, "/chatter", "std_msgs/String")
chatter.advertise()
t0 = time.monotonic()
while ros.get_topic_type("/chatter") == "" and time.monotonic() - t0 < 10:
    time.sleep(0.05)
out["chatter"] = ros.get_topic_type("/chatter")
out["chatter_listed"] = "/chatter" in ros.get_topics()
print(json.dumps(out, default=dict))
sys.stdout.flush()
ros.terminate()
"""


def ask(sp: ServerProcess, token: str = "") -> dict[str, Any]:
    r = subprocess.run(
        [sys.executable, "-c", CLIENT, str(sp.port), token],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    assert r.returncode == 0, r.stderr[-3000:] + sp.log.read_text()[-2000:]
    return dict(json.loads(r.stdout.strip().splitlines()[-1]))


SERVER_TOPICS = {
    "/map": "nav_msgs/msg/OccupancyGrid",
    "/augmented_map": "nav_msgs/msg/OccupancyGrid",
    "/costmap_filter_info": "nav2_msgs/msg/CostmapFilterInfo",
    "/robot/pose": "geometry_msgs/msg/PoseStamped",
    "/augmap/edits": "std_msgs/msg/String",
}


@pytest.mark.slow
def test_roslibpy_lists_topics_types_and_services(server: ServerProcess) -> None:
    out = ask(server)
    t = out["topics"]
    assert t["topics"] == out["get_topics"]
    listed = dict(zip(t["topics"], t["types"], strict=True))
    for name, type_ in SERVER_TOPICS.items():
        assert listed.get(name) == type_, (name, listed)
    assert out["type_map"] == "nav_msgs/msg/OccupancyGrid"
    # full definitions, as Foxglove's rosbridge source reads them (ROS 2: no Header seq)
    raw = out["raw"]
    assert raw["topics"] == t["topics"] and raw["types"] == t["types"]
    defs = dict(zip(raw["topics"], raw["typedefs_full_text"], strict=True))
    grid = defs["/augmented_map"]
    assert grid.startswith("std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n")
    assert "MSG: nav_msgs/MapMetaData\n" in grid and "MSG: geometry_msgs/Pose\n" in grid
    assert "uint32 nanosec" in grid and "seq" not in grid
    assert "float32 multiplier" in defs["/costmap_filter_info"]
    assert defs["/augmap/edits"] == "string data\n"
    assert out["type_none"] == ""
    assert "/augmented_map" in out["for_type2"] and "/augmented_map" in out["for_type1"]
    for name in ("/augmap/undo", "/augmap/redo", "/rosapi/topics", "/rosapi/services"):
        assert name in out["services"], out["services"]
    assert out["service_type"] == "std_srvs/srv/Trigger"
    assert "/augmap/redo" in out["services_for_type"]
    assert out["nodes"] == ["/augmap_server"]
    details = out["node_details"]
    assert "/augmented_map" in details["publishing"] and "/augmap/undo" in details["services"]
    assert "/augmap/edits" in details["subscribing"]
    tm = out["time"]["time"]
    assert tm["secs"] == tm["sec"] > 1.6e9 and 0 <= tm["nsecs"] == tm["nanosec"] < 1e9
    assert "topic" in out["bad_args"]["failed"]  # the argument it expected is named
    assert out["chatter"] == "std_msgs/msg/String" and out["chatter_listed"]


@pytest.mark.slow
def test_rosapi_needs_no_token_but_writes_still_do(tmp_path: Path, map_yaml: Path) -> None:
    sp = ServerProcess(["--map", str(map_yaml), "--token", "s3cret-token-0123"], tmp_path)
    try:
        out = ask(sp)
    finally:
        sp.stop()
    assert "/augmented_map" in out["get_topics"] and "/augmap/undo" in out["services"]
    assert "token" in out["undo"]["failed"]
