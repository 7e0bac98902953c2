"""Two processes over Zenoh: a peer replays a real bag's CDR, ``augmap serve --zenoh --slam``
maps it, and a subscriber decodes the session's outputs with rosbags."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from .conftest import ServeProcess, ros2_bag_prefix, spawn

SCANS = 300

# the .msg text of nav2_msgs/msg/CostmapFilterInfo (nav2_msgs/msg/CostmapFilterInfo.msg)
FILTER_INFO_MSG = """std_msgs/Header header
uint8 type
string filter_mask_topic
float32 base
float32 multiplier
"""


def _rosbags_store() -> Any:
    """A typestore of rosbags' own, independent of augmap.link.msgs."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(FILTER_INFO_MSG, "nav2_msgs/msg/CostmapFilterInfo"))
    return store


def _key(topic: str, msgtype: str, keys: str) -> str:
    if keys == "bridge":
        return topic.strip("/")
    pkg, _, name = msgtype.split("/")
    return f"0/{topic.strip('/')}/{pkg}::msg::dds_::{name}_/*"


class Listener:
    """A plain Zenoh subscriber (no augmap code) with late-joiner history."""

    def __init__(self, endpoint: str, keys: str, topics: dict[str, str]) -> None:
        import zenoh
        import zenoh.ext as ze

        cfg = {
            "mode": "peer",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
        self.got: dict[str, list[bytes]] = {t: [] for t in topics}
        self.lock = threading.Lock()
        self.subs = []
        for topic, msgtype in topics.items():

            def cb(sample: Any, topic: str = topic) -> None:
                with self.lock:
                    self.got[topic].append(sample.payload.to_bytes())

            self.subs.append(
                ze.declare_advanced_subscriber(
                    self.session,
                    _key(topic, msgtype, keys),
                    cb,
                    history=ze.HistoryConfig(detect_late_publishers=True, max_samples=1),
                )
            )

    def wait(self, pred: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if pred():
                    return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@pytest.mark.slow
@pytest.mark.parametrize("keys", ["bridge", "rmw_zenoh"])
def test_bag_to_serve_slam_to_subscriber(
    tmp_path: Path, dataset: Callable[..., Path], endpoint: str, procs: list, keys: str
) -> None:
    src = dataset("slam", "bags", "intel.clf2bag.bag")
    bag = tmp_path / "intel_prefix"
    n_msgs = ros2_bag_prefix(src, bag, SCANS)
    store = _rosbags_store()
    serve = ServeProcess(
        [
            "--zenoh",
            "--zenoh-listen",
            endpoint,
            "--ros-keys",
            keys,
            "--slam",
            "--map-period",
            "0.5",
        ],
        tmp_path,
    )
    topics = {
        "/augmented_map": "nav_msgs/msg/OccupancyGrid",
        "/costmap_filter_info": "nav2_msgs/msg/CostmapFilterInfo",
        "/map": "nav_msgs/msg/OccupancyGrid",
        "/keepout_filter_mask": "nav_msgs/msg/OccupancyGrid",
        "/augmap/link_status": "std_msgs/msg/String",
    }
    lis = Listener(endpoint, keys, topics)
    try:
        # the filter info is latched at start: the listener joined later and still gets it
        assert lis.wait(lambda: bool(lis.got["/costmap_filter_info"]), 60), serve.log.read_text()
        peer = spawn("bag", endpoint, keys, str(bag), "10")
        procs.append(peer)
        out, err = peer.communicate(timeout=240)
        assert f"sent {n_msgs}" in out, err[-2000:]

        # the session tells on /augmap/link_status when every scan is mapped
        def mapped() -> bool:
            st = lis.got["/augmap/link_status"]
            if not st:
                return False
            s = store.deserialize_cdr(st[-1], "std_msgs/msg/String")
            return bool(json.loads(s.data).get("scans_mapped", 0) >= SCANS)

        assert lis.wait(mapped, 240), "the session never mapped every scan"
        time.sleep(3.0)  # the map including the last scans
    finally:
        stats = serve.stop()
        lis.close()
    ing = stats["ingest"]
    assert ing["received"] == SCANS and ing["released"] == SCANS, ing
    assert ing["malformed"] == 0 and ing["no_odometry"] == 0
    assert stats["slam"]["processed"] == SCANS
    assert stats["slam"]["renders"] >= 2
    info = store.deserialize_cdr(
        lis.got["/costmap_filter_info"][-1], topics["/costmap_filter_info"]
    )
    assert info.type == 0 and info.filter_mask_topic == "/keepout_filter_mask"
    assert (info.base, info.multiplier) == (0.0, 1.0)
    aug = store.deserialize_cdr(lis.got["/augmented_map"][-1], topics["/augmented_map"])
    data = np.asarray(aug.data).reshape(aug.info.height, aug.info.width)
    assert aug.header.frame_id == "map" and data.size > 10_000
    assert (data == 100).sum() > 200 and (data == 0).sum() > 5_000  # walls and free space
    robot = store.deserialize_cdr(lis.got["/map"][-1], topics["/map"])
    assert (robot.info.width, robot.info.height) == (aug.info.width, aug.info.height)
    mask = store.deserialize_cdr(
        lis.got["/keepout_filter_mask"][-1], topics["/keepout_filter_mask"]
    )
    assert set(np.unique(np.asarray(mask.data)).tolist()) <= {0, 100}
    assert len(stats["trajectory"]) == SCANS
