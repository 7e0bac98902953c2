"""rosbridge JSON encodings of the messages augmap publishes and accepts."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from augmap.errors import InputError
from augmap.grid.spec import GridSpec
from augmap.server import rosmsg


@given(arrays(np.int8, st.integers(0, 300)))
@settings(max_examples=60, deadline=None)
def test_int8_list_round_trips(a: np.ndarray) -> None:
    assert json.loads(rosmsg.int_list_json(a)) == a.tolist()


@given(arrays(np.uint8, st.integers(0, 300)))
@settings(max_examples=40, deadline=None)
def test_uint8_list_round_trips(a: np.ndarray) -> None:
    assert json.loads(rosmsg.int_list_json(a)) == a.tolist()


def test_int_list_rejects_other_dtypes() -> None:
    with pytest.raises(TypeError):
        rosmsg.int_list_json(np.zeros(3, dtype=np.float32))


def test_occupancy_grid_ros2_and_ros1() -> None:
    spec = GridSpec(0.05, 4, 3, (1.5, -2.0, 0.3), "map")
    data = np.array([[-1, 0, 100, 50], [0, 0, 0, 0], [100, -1, 7, 0]], dtype=np.int8)
    m2 = json.loads(rosmsg.occupancy_grid_json(data, spec, 1700000000.25, "ros2", seq=9))
    assert m2["header"] == {"stamp": {"sec": 1700000000, "nanosec": 250000000}, "frame_id": "map"}
    assert m2["info"]["width"] == 4 and m2["info"]["height"] == 3
    assert isinstance(m2["info"]["width"], int)
    assert m2["data"] == data.reshape(-1).tolist()
    q = m2["info"]["origin"]["orientation"]
    assert math.isclose(2 * math.atan2(q["z"], q["w"]), 0.3)
    m1 = json.loads(rosmsg.occupancy_grid_json(data, spec, 1700000000.25, "ros1", seq=9))
    assert m1["header"] == {
        "seq": 9,
        "stamp": {"secs": 1700000000, "nsecs": 250000000},
        "frame_id": "map",
    }
    assert m1["info"]["map_load_time"] == {"secs": 1700000000, "nsecs": 250000000}
    # and it parses back into the same grid, in either dialect
    for m in (m1, m2):
        g = rosmsg.parse_occupancy_grid(m)
        assert g.spec.width == 4 and g.spec.height == 3
        assert math.isclose(g.spec.origin[2], 0.3)
        np.testing.assert_array_equal(g.data, data)


def test_parse_occupancy_grid_errors_name_the_field() -> None:
    base = {"info": {"resolution": 0.1, "width": 2, "height": 2}, "data": [0, 0, 0, 0]}
    rosmsg.parse_occupancy_grid(base)
    with pytest.raises(InputError, match=r"msg\.data.*4 values, got 3"):
        rosmsg.parse_occupancy_grid({**base, "data": [0, 0, 0]})
    with pytest.raises(InputError, match=r"msg\.data\[1\].*300"):
        rosmsg.parse_occupancy_grid({**base, "data": [0, 300, 0, 0]})
    with pytest.raises(InputError, match=r"msg\.data.*integers"):
        rosmsg.parse_occupancy_grid({**base, "data": [0, "x", 0, 0]})
    with pytest.raises(InputError, match=r"msg\.info\.resolution"):
        rosmsg.parse_occupancy_grid({**base, "info": {"resolution": -1, "width": 2, "height": 2}})
    with pytest.raises(InputError, match=r"msg\.info\.width.*integer"):
        rosmsg.parse_occupancy_grid(
            {**base, "info": {"resolution": 0.1, "width": 2.5, "height": 2}}
        )
    with pytest.raises(InputError, match=r"unknown fields \['bogus'\]"):
        rosmsg.parse_occupancy_grid({**base, "bogus": 1})
    with pytest.raises(InputError, match=r"outside"):
        rosmsg.parse_occupancy_grid({"info": {"resolution": 0.1, "width": 10**5, "height": 10**5}})


def test_pose_stamped_header_filled_and_both_time_spellings() -> None:
    p = rosmsg.parse_pose_stamped({"pose": {"position": {"x": 1, "y": 2}}})
    assert p.frame_id == "map" and p.stamp > 1.6e9
    assert p.position == (1.0, 2.0, 0.0) and p.orientation == (0.0, 0.0, 0.0, 1.0)
    p1 = rosmsg.parse_pose_stamped(
        {"header": {"seq": 3, "stamp": {"secs": 5, "nsecs": 7}, "frame_id": "odom"}, "pose": {}}
    )
    assert p1.stamp == pytest.approx(5 + 7e-9) and p1.frame_id == "odom"
    p2 = rosmsg.parse_pose_stamped({"header": {"stamp": {"sec": 5, "nanosec": 7}}})
    assert p2.stamp == pytest.approx(5 + 7e-9)
    q = rosmsg.PoseStamped.planar(1.0, 2.0, 1.2, stamp=10.0)
    assert rosmsg.parse_pose_stamped(rosmsg.encode_pose_stamped(q, "ros1")).yaw == pytest.approx(
        1.2
    )
    with pytest.raises(InputError, match=r"msg\.pose\.position\.x.*finite"):
        rosmsg.parse_pose_stamped({"pose": {"position": {"x": float("nan")}}})
    with pytest.raises(InputError, match=r"orientation.*zero quaternion"):
        rosmsg.parse_pose_stamped({"pose": {"orientation": {"w": 0}}})


def test_types_names_and_dialects() -> None:
    assert rosmsg.normalise_type("nav_msgs/msg/OccupancyGrid") == "nav_msgs/OccupancyGrid"
    assert rosmsg.normalise_type("std_srvs/srv/Trigger") == "std_srvs/Trigger"
    assert rosmsg.ros2_type("std_srvs/Trigger", "srv") == "std_srvs/srv/Trigger"
    with pytest.raises(InputError, match="type"):
        rosmsg.normalise_type("no slash")
    assert rosmsg.type_dialect("nav_msgs/msg/OccupancyGrid", "ros1") == "ros2"
    assert rosmsg.type_dialect("nav_msgs/OccupancyGrid", "ros1") == "ros1"
    assert rosmsg.normalise_name("map") == "/map" == rosmsg.normalise_name("//map/")
    with pytest.raises(InputError, match="topic"):
        rosmsg.normalise_name("../../etc/passwd ")
    with pytest.raises(InputError, match="topic"):
        rosmsg.normalise_name("")


def test_dumps_is_ascii_and_nan_is_null() -> None:
    s = rosmsg.dumps({"data": "Küche ✓", "x": float("nan"), "y": [float("inf"), 1.0]})
    assert s.isascii() and "\\u00fc" in s
    assert json.loads(s) == {"data": "Küche ✓", "x": None, "y": [None, 1.0]}


def test_convert_dialect_rewrites_times_and_headers() -> None:
    msg = {
        "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "a"},
        "items": [{"t": {"secs": 3, "nsecs": 4}}],
    }
    r1 = rosmsg.convert_dialect(msg, "ros1")
    assert r1["header"] == {"seq": 0, "stamp": {"secs": 1, "nsecs": 2}, "frame_id": "a"}
    assert r1["items"][0]["t"] == {"secs": 3, "nsecs": 4}
    r2 = rosmsg.convert_dialect(r1, "ros2")
    assert r2["header"] == {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "a"}
    assert r2["items"][0]["t"] == {"sec": 3, "nanosec": 4}
