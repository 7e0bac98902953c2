"""RIHS01 type hashes computed from rosbags' definitions against hashes ROS 2 itself published.

Sources of the expected values (public generated code and documentation):

- std_msgs/msg/String: ros2/rmw_zenoh, docs/design.md (the ``chatter`` key example);
- sensor_msgs/msg/LaserScan, builtin_interfaces/msg/Time, std_msgs/msg/Header:
  hpmicro/hpm_sdk, middleware/microros/kilted/include/sensor_msgs/sensor_msgs/msg/detail/
  laser_scan__description.c (rosidl_generator_c output);
- nav_msgs/msg/Odometry and the geometry_msgs types it references: hpmicro/hpm_sdk,
  .../nav_msgs/nav_msgs/msg/detail/odometry__description.c;
- nav_msgs/msg/OccupancyGrid, nav_msgs/msg/MapMetaData: hpmicro/hpm_sdk,
  .../nav_msgs/nav_msgs/msg/detail/occupancy_grid__description.c;
- nav2_msgs/msg/CostmapFilterInfo: PlutoXXIV/repoams,
  build/nav2_msgs/rosidl_generator_c/nav2_msgs/msg/detail/costmap_filter_info__description.c
  (checks the .msg text augmap registers for this type as well).
"""

from __future__ import annotations

import pytest

from augmap.link import msgs
from augmap.link.typehash import field_type, type_description, type_hash

PUBLISHED = {
    "std_msgs/msg/String": "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "sensor_msgs/msg/LaserScan": (
        "64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828"
    ),
    "builtin_interfaces/msg/Time": (
        "b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197"
    ),
    "std_msgs/msg/Header": "f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "nav_msgs/msg/Odometry": "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/PoseWithCovariance": (
        "9a7c0fd234b7f45c6098745ecccd773ca1085670e64107135397aee31c02e1bb"
    ),
    "geometry_msgs/msg/TwistWithCovariance": (
        "49f574f033f095d8b6cd1beaca5ca7925e296e84af1716d16c89d38b059c8c18"
    ),
    "geometry_msgs/msg/Quaternion": (
        "8a765f66778c8ff7c8ab94afcc590a2ed5325a1d9a076ffff38fbce36f458684"
    ),
    "geometry_msgs/msg/Vector3": "cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
    "nav_msgs/msg/OccupancyGrid": (
        "8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7"
    ),
    "nav_msgs/msg/MapMetaData": "2772d4b2000ef2b35dbaeb80fd3946c1369f817fb4f75677d916d27c17d763c8",
    "nav2_msgs/msg/CostmapFilterInfo": (
        "61ce391bf7690f76a331c01c9d5ce8ca71e6c99273b9fb75e48380f05c6dfdc8"
    ),
}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_hash_matches_ros2(name: str) -> None:
    assert msgs.rihs01(name) == "RIHS01_" + PUBLISHED[name]


def test_hash_depends_on_field_types() -> None:
    fd = dict(msgs.typestore().fielddefs)
    consts, _ = fd["std_msgs/msg/String"]
    # the same field name with another type is another type
    from rosbags.typesys.base import Nodetype

    fd["std_msgs/msg/String"] = (consts, [("data", (Nodetype.BASE, ("string", 10)))])
    assert type_hash(fd, "std_msgs/msg/String") != msgs.rihs01("std_msgs/msg/String")


def test_field_type_ids() -> None:
    from rosbags.typesys import get_types_from_msg

    defs = get_types_from_msg(
        "byte a\nchar b\nstring<=5 c\nint32[<=3] d\nfloat64[4] e\nbool[] f\nint8 K=3\n", "x/msg/Y"
    )
    _, fields = defs["x/msg/Y"]
    got = {n: field_type(node) for n, node in fields}
    assert got["a"]["type_id"] == 16  # byte is octet
    assert got["b"]["type_id"] == 3  # char is uint8
    assert got["c"] == {"type_id": 21, "capacity": 0, "string_capacity": 5, "nested_type_name": ""}
    assert got["d"]["type_id"] == 6 + 96
    assert got["e"] == {
        "type_id": 11 + 48,
        "capacity": 4,
        "string_capacity": 0,
        "nested_type_name": "",
    }
    assert got["f"]["type_id"] == 15 + 144
    assert len(fields) == 6  # the constant is not a field


def test_referenced_types_sorted_and_complete() -> None:
    d = type_description(msgs.typestore().fielddefs, "nav_msgs/msg/Odometry")
    names = [t["type_name"] for t in d["referenced_type_descriptions"]]
    assert names == sorted(names)
    assert "geometry_msgs/msg/Twist" in names and "builtin_interfaces/msg/Time" in names


def test_unknown_type() -> None:
    with pytest.raises(KeyError):
        type_hash(msgs.typestore().fielddefs, "nope/msg/Nope")
