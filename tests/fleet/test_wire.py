"""The fleet's keys and info document: valid ones parse, anything else is a clear InputError."""

from __future__ import annotations

import contextlib
import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.fleet import wire


def test_keys_round_trip() -> None:
    assert wire.key("robot", "R1", "map") == "fleet/robot/R1/map"
    assert wire.parse_agent_key("fleet/hmd/H_2/map_updates") == ("hmd", "H_2", "map_updates")
    assert wire.parse_agent_key(wire.alive_key("robot", "r")) == ("robot", "r", "alive")
    for bad in ("fleet/robot/1abc/map", "fleet/car/R1/map", "other/robot/R1/map", "fleet/robot"):
        with pytest.raises(InputError):
            wire.parse_agent_key(bad)


def test_info_fields_checked() -> None:
    d = wire.parse_info(json.dumps({"kind": "robot", "id": "R1", "start_pose": [1, 2, 0.5]}))
    assert d["start_pose"] == [1.0, 2.0, 0.5]
    cases = [
        ({"kind": "robot", "id": "R1", "start_pose": [1, 2]}, "start_pose"),
        ({"kind": "robot", "id": "R1", "start_pose": [1, 2, float("nan")]}, "start_pose"),
        ({"kind": "robot", "id": "R1", "alignment": [0, 0, 0]}, "alignment"),
        ({"kind": "hmd", "id": "R1", "start_pose": [0, 0, 0]}, "start_pose"),
        ({"kind": "hmd", "id": "-"}, "agent id"),
        ([1, 2], "JSON object"),
    ]
    for doc, word in cases:
        with pytest.raises(InputError, match=word):
            wire.parse_info(json.dumps(doc))
    with pytest.raises(InputError, match="not JSON"):
        wire.parse_info("{")
    with pytest.raises(InputError, match="bytes"):
        wire.parse_info(" " * (wire.MAX_INFO_BYTES + 1))


def test_pose_argument() -> None:
    x, y, yaw = wire.parse_pose_arg("1.5,-2,90", "--start-pose")
    assert (x, y) == (1.5, -2.0) and yaw == pytest.approx(math.pi / 2)
    for bad in ("1,2", "a,b,c", "1,2,inf", ""):
        with pytest.raises(InputError, match="--start-pose"):
            wire.parse_pose_arg(bad, "--start-pose")


@given(st.text(max_size=300))
def test_fuzz_info(text: str) -> None:
    try:
        d = wire.parse_info(text)
    except InputError:
        return
    assert d["kind"] in wire.KINDS


@given(st.text(max_size=80))
def test_fuzz_keys_and_poses(text: str) -> None:
    for f in (wire.parse_agent_key, lambda t: wire.parse_pose_arg(t, "--x")):
        with contextlib.suppress(InputError):
            f(text)
