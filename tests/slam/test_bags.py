"""Bag reader on ROS 1 / ROS 2 (sqlite3 and mcap) bags written here with rosbags."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from augmap.cli import app
from augmap.errors import InputError
from augmap.geometry import Pose2, yaw_to_quat
from augmap.slam.bags import read_bag
from augmap.slam.evaluate import read_tum
from augmap.slam.logs import read_carmen
from augmap.slam.run import is_bag, load_scans
from tests.slam.synthetic import loop_path, make_scans


def _msgs(store, n: int = 30, with_odom: bool = True, tf_odom: bool = False):  # type: ignore[no-untyped-def]
    if "tf2_msgs/msg/TFMessage" not in store.types:  # ROS 1 noetic store lacks tf2_msgs
        from rosbags.typesys import get_types_from_msg

        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    H = T["std_msgs/msg/Header"]
    ros1 = "seq" in H.__dataclass_fields__

    def Header(stamp: object, frame_id: str) -> object:
        return (
            H(seq=0, stamp=stamp, frame_id=frame_id) if ros1 else H(stamp=stamp, frame_id=frame_id)
        )

    truth = loop_path()[:n]
    scans = make_scans(truth, seed=0)
    out = []

    def tf(parent: str, child: str, p: Pose2, sec: int, nsec: int):  # type: ignore[no-untyped-def]
        q = yaw_to_quat(p.yaw)
        return T["geometry_msgs/msg/TransformStamped"](
            header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=p.x, y=p.y, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    static = T["tf2_msgs/msg/TFMessage"](
        transforms=[tf("base_link", "laser", Pose2(0.15, 0.0, 0.0), 0, 0)]
    )
    out.append(("/tf_static", "tf2_msgs/msg/TFMessage", static, 0))
    for i, s in enumerate(scans):
        sec, nsec = 1000 + i // 5, (i % 5) * 200_000_000
        stamp_ns = sec * 1_000_000_000 + nsec
        assert s.odom is not None
        if with_odom:
            q = yaw_to_quat(s.odom.yaw)
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=s.odom.x, y=s.odom.y, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            )
            od = T["nav_msgs/msg/Odometry"](
                header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                        angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    ),
                    covariance=np.zeros(36),
                ),
            )
            out.append(("/odom", "nav_msgs/msg/Odometry", od, stamp_ns))
        if tf_odom:
            out.append(
                (
                    "/tf",
                    "tf2_msgs/msg/TFMessage",
                    T["tf2_msgs/msg/TFMessage"](
                        transforms=[tf("odom", "base_link", s.odom, sec, nsec)]
                    ),
                    stamp_ns,
                )
            )
        ls = T["sensor_msgs/msg/LaserScan"](
            header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="laser"),
            angle_min=s.angle_min,
            angle_max=s.angle_min + s.angle_increment * (s.n_beams - 1),
            angle_increment=s.angle_increment,
            time_increment=0.0,
            scan_time=0.1,
            range_min=0.05,
            range_max=30.0,
            ranges=s.ranges.astype(np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )
        out.append(("/scan", "sensor_msgs/msg/LaserScan", ls, stamp_ns + 1))
    return out, scans


def _write2(path: Path, plugin: StoragePlugin, **kw) -> list:  # type: ignore[no-untyped-def]
    store = get_typestore(Stores.ROS2_HUMBLE)
    msgs, scans = _msgs(store, **kw)
    with Writer2(path, version=8, storage_plugin=plugin) as w:
        conns = {}
        for topic, mtype, msg, t in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mtype, typestore=store)
            w.write(conns[topic], t, store.serialize_cdr(msg, mtype))
    return scans


def _write1(path: Path) -> list:  # type: ignore[no-untyped-def]
    store = get_typestore(Stores.ROS1_NOETIC)
    msgs, scans = _msgs(store)
    with Writer1(path) as w:
        conns = {}
        for topic, mtype, msg, t in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mtype, typestore=store)
            w.write(conns[topic], t, store.serialize_ros1(msg, mtype))
    return scans


def _check(bag_scans: list, written: list, offset: float = 0.15) -> None:
    assert len(bag_scans) == len(written)
    for a, b in zip(bag_scans, written, strict=True):
        assert np.allclose(a.ranges, b.ranges)
        assert a.angle_increment == pytest.approx(b.angle_increment)
        assert a.odom is not None and b.odom is not None
        assert a.odom.between(b.odom).translation_norm() < 1e-6
        assert a.laser_offset.x == pytest.approx(offset)
        assert a.range_max == pytest.approx(30.0)
    assert bag_scans[1].timestamp_text == "1000.200000"


@pytest.mark.parametrize("plugin", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_ros2_bag(tmp_path: Path, plugin: StoragePlugin) -> None:
    p = tmp_path / "bag2"
    written = _write2(p, plugin)
    assert is_bag(p)
    bag = read_bag(p)
    assert bag.scan_topic == "/scan" and bag.odom_source == "/odom"
    assert bag.base_frame == "base_link"
    _check(bag.scans, written)
    if plugin == StoragePlugin.MCAP:
        bare = next(p.glob("*.mcap"))
        moved = tmp_path / "bare.mcap"
        bare.rename(moved)
        _check(read_bag(moved).scans, written)


def test_ros1_bag(tmp_path: Path) -> None:
    p = tmp_path / "b.bag"
    written = _write1(p)
    loaded = load_scans(p)
    assert loaded.kind == "bag"
    _check(loaded.scans, written)


def test_odometry_from_tf(tmp_path: Path) -> None:
    p = tmp_path / "tfbag"
    written = _write2(p, StoragePlugin.SQLITE3, with_odom=False, tf_odom=True)
    bag = read_bag(p)
    assert bag.odom_source == "/tf odom->base_link"
    _check(bag.scans, written)


def test_bag_errors(tmp_path: Path) -> None:
    p = tmp_path / "bag2"
    _write2(p, StoragePlugin.SQLITE3)
    with pytest.raises(InputError, match="no LaserScan topic '/front'"):
        read_bag(p, scan_topic="/front")
    with pytest.raises(InputError, match="no Odometry topic '/wheel'"):
        read_bag(p, odom_topic="/wheel")
    with pytest.raises(InputError, match="no such bag"):
        read_bag(tmp_path / "none.bag")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(InputError, match="cannot read bag"):
        read_bag(junk)
    assert math.isfinite(read_bag(p).scans[0].timestamp)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["intel", "aces"])
def test_real_bag_maps_like_its_carmen_log(
    tmp_path: Path, dataset: Callable[..., Path], name: str
) -> None:
    """The benchmark's ROS 1 bag (stamps rewritten as t0 + i / rate) and the CARMEN log it was
    converted from hold the same ranges and odometry; with the beam spacing the converter lost
    restored (--angle-increment 1) the bag maps like the log, and relations score the bag's
    trajectory through --stamps-from (scan index).

    The trajectories are not yet equal to 1 mm: the bag's range limits (0.1 .. 80 m against
    0 .. 81.83 m) and its rewritten stamps (the motion filter's time trigger) differ.
    """
    bag = dataset("slam", "bags", f"{name}.clf2bag.bag")
    log = dataset("slam", name, f"{name}.clf.bz2")
    rel = dataset("slam", name, f"{name}.relations")
    n = 400
    b = read_bag(bag).scans
    c = read_carmen(log).scans
    assert len(b) == len(c)
    for sb, sc in zip(b[:n], c[:n], strict=True):
        assert np.array_equal(sb.ranges, sc.ranges)
        assert sb.odom is not None and sc.odom is not None
        assert sb.odom.between(sc.odom).translation_norm() < 1e-9
        # the converter wrote 180 beams spanning exactly 180 deg (pi / 179 apart); CARMEN's
        # 180-beam FLASER is 1 deg apart (the last beam of 181 dropped)
        assert sb.angle_min == pytest.approx(sc.angle_min, abs=1e-6)
        assert sb.angle_increment == pytest.approx(math.pi / (len(sb.ranges) - 1), rel=1e-6)
        assert sc.angle_increment == pytest.approx(math.radians(1.0), rel=1e-9)
    outs = {}
    for kind, path in (("bag", bag), ("log", log)):
        out = tmp_path / kind
        fix = ["--angle-increment", "1"] if kind == "bag" else []
        r = CliRunner().invoke(
            app, ["slam", str(path), "--out", str(out), "--quiet", "--max-scans", str(n), *fix]
        )
        assert r.exit_code == 0, r.output
        outs[kind] = out / "trajectory.txt"
    tb, tl = read_tum(outs["bag"]), read_tum(outs["log"])
    assert len(tb) == len(tl) == n
    worst = max(pb.between(pl).translation_norm() for (_, pb), (_, pl) in zip(tb, tl, strict=True))
    assert worst < 0.1, worst  # measured 0.053 m on Intel (0.077 m without the fix)
    # the bag's stamps are not the log's: scoring needs the log's stamps by scan index
    want = CliRunner().invoke(
        app, ["eval", "relations", str(outs["log"]), str(rel), "--json", "--max-missing", "1"]
    )
    got = CliRunner().invoke(
        app,
        [
            "eval",
            "relations",
            str(outs["bag"]),
            str(rel),
            "--json",
            "--max-missing",
            "1",
            "--stamps-from",
            str(log),
        ],
    )
    assert want.exit_code == 0 and got.exit_code == 0, got.output
    a, g = json.loads(want.output), json.loads(got.output)
    assert a["n"] == g["n"] > 20
    assert g["trans_mean"] == pytest.approx(a["trans_mean"], abs=0.01)
    plain = CliRunner().invoke(app, ["eval", "relations", str(outs["bag"]), str(rel)])
    assert isinstance(plain.exception, InputError) and "--stamps-from" in str(plain.exception)
