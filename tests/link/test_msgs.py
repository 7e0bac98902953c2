"""CDR builders and parsers of the robot link (rosbags' serialisers), fuzzed."""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.link import msgs


def _scan_cdr(stamp: float = 12.5, n: int = 180, frame: str = "laser") -> bytes:
    s = msgs.typestore()
    m = s.types[msgs.LASER_SCAN](
        header=msgs.header(frame, stamp),
        angle_min=-math.pi / 2,
        angle_max=math.pi / 2,
        angle_increment=math.pi / (n - 1),
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.1,
        range_max=30.0,
        ranges=np.linspace(1, 5, n, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )
    return msgs.serialize(m, msgs.LASER_SCAN)


def test_grid_round_trip() -> None:
    spec = GridSpec(0.05, 40, 30, (1.0, -2.0, 0.25), "map")
    data = np.random.default_rng(1).integers(-1, 101, spec.shape).astype(np.int8)
    spec2, data2, stamp = msgs.parse_occupancy_grid(msgs.occupancy_grid(data, spec, 7.25), "/m")
    assert np.array_equal(data2, data)
    assert spec2.shape == spec.shape and spec2.frame_id == "map"
    assert spec2.origin == pytest.approx(spec.origin) and stamp == pytest.approx(7.25)


def test_grid_bad_values_named() -> None:
    spec = GridSpec(0.1, 3, 2)
    data = np.zeros(spec.shape, dtype=np.int8)
    data[1, 2] = 101
    with pytest.raises(InputError, match=r"/m: field 'data' cell \(2, 1\) is 101"):
        msgs.parse_occupancy_grid(msgs.occupancy_grid(data, spec, 0.0), "/m")


def test_update_and_filter_info_decode_with_rosbags() -> None:
    store = msgs.typestore()
    part = np.arange(6, dtype=np.int8).reshape(2, 3)
    u = store.deserialize_cdr(
        msgs.occupancy_grid_update(part, 4, 5, "map", 1.0), msgs.OCCUPANCY_GRID_UPDATE
    )
    assert (u.x, u.y, u.width, u.height) == (4, 5, 3, 2)
    assert list(u.data) == list(range(6))
    f = store.deserialize_cdr(
        msgs.costmap_filter_info("/keepout_filter_mask", "map", 2.0), msgs.COSTMAP_FILTER_INFO
    )
    assert (f.type, f.filter_mask_topic, f.base, f.multiplier) == (
        0,
        "/keepout_filter_mask",
        0.0,
        1.0,
    )


def test_scan_tf_odom() -> None:
    s = msgs.parse_scan(_scan_cdr(), "/scan")
    assert s.frame_id == "laser" and len(s.ranges) == 180 and s.stamp == 12.5
    assert s.stamp_text == "12.500000"
    trs = msgs.parse_tf(msgs.tf_message([("odom", "base_link", Pose2(1, 2, 0.5), 3.0)]))
    assert trs[0].parent == "odom" and trs[0].child == "base_link"
    assert trs[0].pose.yaw == pytest.approx(0.5)
    store = msgs.typestore()
    od = store.types[msgs.ODOMETRY](
        header=msgs.header("odom", 4.0),
        child_frame_id="base_link",
        pose=store.types["geometry_msgs/msg/PoseWithCovariance"](
            pose=msgs._pose(1.0, 2.0, -1.0), covariance=np.zeros(36)
        ),
        twist=store.types["geometry_msgs/msg/TwistWithCovariance"](
            twist=store.types["geometry_msgs/msg/Twist"](
                linear=store.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=store.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
            covariance=np.zeros(36),
        ),
    )
    t = msgs.parse_odometry(msgs.serialize(od, msgs.ODOMETRY))
    assert (t.parent, t.child, t.stamp) == ("odom", "base_link", 4.0)
    assert t.pose.yaw == pytest.approx(-1.0)


def test_type_names() -> None:
    assert msgs.canonical_type("nav_msgs/OccupancyGrid") == "nav_msgs/msg/OccupancyGrid"
    assert msgs.dds_type_name("nav_msgs/OccupancyGrid") == "nav_msgs::msg::dds_::OccupancyGrid_"
    with pytest.raises(InputError):
        msgs.canonical_type("OccupancyGrid")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_parsers_fuzz(data: bytes) -> None:
    for parse in (msgs.parse_scan, msgs.parse_odometry, msgs.parse_tf, msgs.parse_occupancy_grid):
        with contextlib.suppress(InputError):
            parse(data)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 400), st.integers(0, 255))
def test_scan_fuzz_mutations(pos: int, val: int) -> None:
    raw = bytearray(_scan_cdr())
    raw[pos % len(raw)] = val
    try:
        s = msgs.parse_scan(bytes(raw))
    except InputError:
        return
    assert s.ranges.dtype == np.float32
