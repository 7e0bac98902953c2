"""The Zenoh link against a Zenoh peer in another process: keys, latching, liveliness."""

from __future__ import annotations

import json
import threading
import time

import pytest

from augmap.errors import InputError
from augmap.link import msgs
from augmap.link.zenoh_link import (
    ZenohLink,
    ZenohOptions,
    attachment,
    parse_attachment,
    qos_keyexpr,
    topic_key,
)

from .conftest import spawn


def test_key_formats() -> None:
    assert topic_key("/scan", msgs.LASER_SCAN, "bridge") == "scan"
    assert topic_key("/augmap/objects", msgs.STRING, "bridge") == "augmap/objects"
    # the example of rmw_zenoh's docs/design.md
    assert topic_key("/chatter", msgs.STRING, "rmw_zenoh", 0) == (
        "0/chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert topic_key("scan", msgs.LASER_SCAN, "rmw_zenoh", 7, "*") == (
        "7/scan/sensor_msgs::msg::dds_::LaserScan_/*"
    )
    with pytest.raises(InputError):
        topic_key("/bad topic", msgs.STRING, "bridge")
    with pytest.raises(InputError, match="--ros-keys"):
        topic_key("/scan", msgs.STRING, "dds")


def test_options_checked() -> None:
    with pytest.raises(InputError, match="--zenoh-connect"):
        ZenohOptions(connect=("localhost:7447",)).check()
    with pytest.raises(InputError, match="router"):
        ZenohOptions(mode="client").check()
    with pytest.raises(InputError, match="--domain-id"):
        ZenohOptions(domain_id=999).check()
    cfg = json.loads(ZenohOptions(connect=("tcp/127.0.0.1:7447",)).config_json())
    assert cfg["scouting"]["multicast"]["enabled"] is False


def test_attachment_layout() -> None:
    gid = bytes(range(16))
    a = attachment(7, 123456789, gid)
    assert len(a) == 33 and a[:8] == (7).to_bytes(8, "little") and a[16] == 16
    assert parse_attachment(a) == (7, 123456789, gid)
    assert qos_keyexpr(True, 1) == "1:1:1,1:,:,:,,"


def _parse_token(key: str) -> dict[str, str]:
    """The checks rmw_zenoh's Entity::make(keyexpr) does on a liveliness token."""
    parts = key.split("/")
    assert parts[0] == "@ros2_lv" and all(parts), key
    assert parts[5] in ("NN", "MP", "MS", "SS", "SC"), key
    names = ["admin", "domain", "zid", "nid", "id", "kind", "enclave", "ns", "node"]
    if parts[5] != "NN":
        assert len(parts) == 13, key
        names += ["topic", "type", "hash", "qos"]
        q = parts[12].split(":")
        assert len(q) >= 6 and len(q[2].split(",")) == 2, key
    else:
        assert len(parts) == 9, key
    return dict(zip(names, parts, strict=True))


@pytest.mark.parametrize("keys", ["bridge", "rmw_zenoh"])
def test_latched_reaches_late_joiner(endpoint: str, procs: list, keys: str) -> None:
    p = spawn("latched", endpoint, keys)
    procs.append(p)
    line = p.stdout.readline() if p.stdout else ""
    assert line.startswith("ready"), (line, p.stderr.read() if p.stderr else "")
    peer_zid = line.split()[1]
    time.sleep(0.3)  # the map was put before we existed
    got: list[bytes] = []
    chatter: list[bytes] = []
    ev = threading.Event()

    def on_map(topic: str, data: bytes) -> None:
        got.append(data)
        ev.set()

    link = ZenohLink(ZenohOptions(connect=(endpoint,), keys=keys))
    try:
        link.subscribe("/map", msgs.OCCUPANCY_GRID, on_map, latched=True)
        link.subscribe("/chatter", msgs.STRING, lambda t, d: chatter.append(d))
        assert ev.wait(10.0), "the latched map never reached the late subscriber"
        spec, data, stamp = msgs.parse_occupancy_grid(got[0])
        assert spec.shape == (3, 4) and int(data[0, 2]) == 100 and stamp == 5.0
        assert chatter == []  # a volatile topic is not replayed
        # a plain get on the key answers with the last value too (the queryable)
        key = link.key("/map", msgs.OCCUPANCY_GRID, subscribe=True)
        replies = [r.ok.payload.to_bytes() for r in link.session.get(key, timeout=3.0) if r.ok]
        assert replies and msgs.parse_occupancy_grid(replies[0])[0].shape == (3, 4)
        if keys == "rmw_zenoh":
            toks = [
                str(r.ok.key_expr)
                for r in link.session.liveliness().get("@ros2_lv/**", timeout=3.0)
                if r.ok
            ]
            parsed = [_parse_token(t) for t in toks if f"/{peer_zid}/" in t]
            kinds = sorted(t["kind"] for t in parsed)
            assert kinds == ["MP", "MP", "NN"], toks
            mp = next(t for t in parsed if t["kind"] == "MP" and t["topic"] == "%map")
            assert mp["type"] == "nav_msgs::msg::dds_::OccupancyGrid_"
            assert mp["hash"] == msgs.rihs01(msgs.OCCUPANCY_GRID)
            assert mp["qos"].split(":")[1] == "1"  # TRANSIENT_LOCAL
            assert mp["node"] == "peer"
    finally:
        link.close()
        if p.stdin:
            p.stdin.close()
        p.wait(10)


def test_bad_endpoint_is_input_error() -> None:
    with pytest.raises(InputError):
        ZenohLink(ZenohOptions(listen=("tcp/999.1.1.1:1",)))
