"""rosapi over rosbridge, asked by the real roslibpy client of a real ``augmap serve``."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from .conftest import ServerProcess


@pytest.fixture
def ros(server: ServerProcess) -> Iterator[Any]:
    import roslibpy

    # the asyncio transport: its own loop per client (twisted's reactor starts once per process)
    r = roslibpy.Ros(host="127.0.0.1", port=server.port, is_secure=False, transport="asyncio")
    r.run(timeout=20)
    try:
        yield r
    finally:
        r.terminate()


SERVER_TOPICS = {
    "/map": "nav_msgs/msg/OccupancyGrid",
    "/augmented_map": "nav_msgs/msg/OccupancyGrid",
    "/costmap_filter_info": "nav2_msgs/msg/CostmapFilterInfo",
    "/robot/pose": "geometry_msgs/msg/PoseStamped",
    "/augmap/edits": "std_msgs/msg/String",
}


@pytest.mark.slow
def test_roslibpy_lists_topics_types_and_services(ros: Any) -> None:
    import roslibpy

    names = ros.get_topics()
    t = roslibpy.Service(ros, "/rosapi/topics", "rosapi/Topics").call(
        roslibpy.ServiceRequest({}), timeout=10
    )
    assert t["topics"] == names
    listed = dict(zip(t["topics"], t["types"], strict=True))
    for name, type_ in SERVER_TOPICS.items():
        assert listed.get(name) == type_, (name, listed)
    assert ros.get_topic_type("/augmented_map") == "nav_msgs/msg/OccupancyGrid"
    assert ros.get_topic_type("/no/such/topic") == ""
    assert "/augmented_map" in ros.get_topics_for_type("nav_msgs/msg/OccupancyGrid")
    assert "/augmented_map" in ros.get_topics_for_type("nav_msgs/OccupancyGrid")  # ROS 1 spelling

    services = ros.get_services()
    for name in ("/augmap/undo", "/augmap/redo", "/rosapi/topics", "/rosapi/services"):
        assert name in services, services
    assert ros.get_service_type("/augmap/undo") == "std_srvs/srv/Trigger"
    assert "/augmap/redo" in ros.get_services_for_type("std_srvs/srv/Trigger")
    assert ros.get_nodes() == ["/augmap_server"]
    details = ros.get_node_details("/augmap_server")
    assert "/augmented_map" in details["publishing"] and "/augmap/undo" in details["services"]

    # a topic a client advertises is listed with its type, and goes when the client leaves
    chatter = roslibpy.Topic(ros, "/chatter", "std_msgs/String")
    chatter.advertise()
    t0 = time.monotonic()
    while ros.get_topic_type("/chatter") == "" and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    assert ros.get_topic_type("/chatter") == "std_msgs/msg/String"
    assert "/chatter" in ros.get_topics()

    # bad arguments: the service fails with a message naming what it expected
    with pytest.raises(roslibpy.core.ServiceException, match="topic"):
        roslibpy.Service(ros, "/rosapi/topic_type", "rosapi/TopicType").call(
            roslibpy.ServiceRequest({"nope": 1}), timeout=10
        )
    ros.get_time()  # answers (ROS 1 and ROS 2 field names)


@pytest.mark.slow
def test_rosapi_needs_no_token_but_writes_still_do(tmp_path: Path, map_yaml: Path) -> None:
    import roslibpy

    sp = ServerProcess(["--map", str(map_yaml), "--token", "s3cret-token-0123"], tmp_path)
    r = roslibpy.Ros(host="127.0.0.1", port=sp.port, is_secure=False, transport="asyncio")
    try:
        r.run(timeout=20)
        assert "/augmented_map" in r.get_topics()
        with pytest.raises(roslibpy.core.ServiceException, match="token"):
            roslibpy.Service(r, "/augmap/undo", "std_srvs/Trigger").call(
                roslibpy.ServiceRequest({}), timeout=10
            )
    finally:
        r.terminate()
        sp.stop()
