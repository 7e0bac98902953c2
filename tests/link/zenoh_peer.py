"""A separate Zenoh peer process for the link tests (run as a script, not collected).

    python zenoh_peer.py latched ENDPOINT KEYS         # latched /map + String, then wait
    python zenoh_peer.py bag ENDPOINT KEYS BAG RATE    # publish a ROS 2 bag's raw CDR, then exit
    python zenoh_peer.py router ENDPOINT               # a Zenoh router listening on ENDPOINT
    python zenoh_peer.py latched-client ROUTER KEYS    # ``latched`` as a client of a router

``bag`` sends the bag's own CDR bytes (written by rosbags), keyed like zenoh-bridge-ros2dds or
rmw_zenoh, at RATE times the bag's speed, and prints ``sent N`` at the end.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def _session(endpoint: str, listen: bool):
    import zenoh

    cfg = {"mode": "peer", "scouting": {"multicast": {"enabled": False}}}
    cfg["listen" if listen else "connect"] = {"endpoints": [endpoint]}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def router(endpoint: str) -> None:
    import zenoh

    cfg = {"mode": "router", "listen": {"endpoints": [endpoint]}}
    cfg["scouting"] = {"multicast": {"enabled": False}}
    s = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    print("ready", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    s.close()


def latched(endpoint: str, keys: str, client: bool = False) -> None:
    import numpy as np

    from augmap.grid.spec import GridSpec
    from augmap.link import msgs
    from augmap.link.zenoh_link import ZenohLink, ZenohOptions

    if client:
        opts = ZenohOptions(mode="client", connect=(endpoint,), keys=keys, node_name="peer")
    else:
        opts = ZenohOptions(listen=(endpoint,), keys=keys, node_name="peer")
    link = ZenohLink(opts)
    spec = GridSpec(0.1, 4, 3, (0.0, 0.0, 0.0))
    data = np.array([[-1, 0, 100, 50], [0, 0, 0, 0], [100, 100, -1, -1]], dtype=np.int8)
    link.advertise("/map", msgs.OCCUPANCY_GRID, latched=True).put(
        msgs.occupancy_grid(data, spec, 5.0)
    )
    link.advertise("/chatter", msgs.STRING).put(msgs.string("volatile"))
    print("ready", link.zid, flush=True)
    sys.stdin.read()  # until the test closes our stdin
    link.close()


def bag(endpoint: str, keys: str, path: str, rate: float) -> None:
    from rosbags.rosbag2 import Reader

    from augmap.link.zenoh_link import topic_key

    s = _session(endpoint, listen=False)
    time.sleep(0.5)  # let the link connect
    with Reader(Path(path)) as reader:
        conns = list(reader.connections)
        pubs = {c.id: s.declare_publisher(topic_key(c.topic, c.msgtype, keys)) for c in conns}
        end = time.monotonic() + 20.0  # until the session's subscribers are matched
        while time.monotonic() < end and not all(
            p.matching_status.matching
            for c, p in zip(conns, pubs.values(), strict=True)
            if c.topic != "/tf_static"
        ):
            time.sleep(0.05)
        t0_bag = None
        t0 = time.monotonic()
        n = 0
        for conn, stamp, raw in reader.messages():
            if t0_bag is None:
                t0_bag = stamp
            due = t0 + (stamp - t0_bag) * 1e-9 / rate
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            pubs[conn.id].put(bytes(raw))
            n += 1
    time.sleep(0.5)
    print(f"sent {n}", flush=True)
    s.close()


if __name__ == "__main__":
    role = sys.argv[1]
    if role == "latched":
        latched(sys.argv[2], sys.argv[3])
    elif role == "latched-client":
        latched(sys.argv[2], sys.argv[3], client=True)
    elif role == "router":
        router(sys.argv[2])
    elif role == "bag":
        bag(sys.argv[2], sys.argv[3], sys.argv[4], float(sys.argv[5]))
    else:
        raise SystemExit(f"unknown role {role!r}")
