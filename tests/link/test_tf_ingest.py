"""TF buffer and scan ingestion: late, out-of-order, duplicate scans and TF gaps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from augmap.geometry import Pose2
from augmap.link import msgs
from augmap.link.ingest import ScanIngest
from augmap.link.tf import TfBuffer


def _scan(stamp: float, frame: str = "laser") -> msgs.Scan:
    return msgs.Scan(stamp, frame, -1.5, 0.01, 0.1, 30.0, np.ones(300, np.float32), f"{stamp:.6f}")


def test_tf_interpolation_chain_and_status() -> None:
    tf = TfBuffer(max_gap=1.0)
    tf.add("base_link", "laser", 0.0, Pose2(0.2, 0.0, 0.0), static=True)
    tf.add("odom", "base_link", 1.0, Pose2(0.0, 0.0, 0.0))
    tf.add("odom", "base_link", 2.0, Pose2(1.0, 0.0, math.pi / 2))
    st, p = tf.lookup("odom", "laser", 1.5)
    assert st == "ok" and p is not None
    assert p.x == pytest.approx(0.5 + 0.2 * math.cos(math.pi / 4))
    assert p.yaw == pytest.approx(math.pi / 4)
    assert tf.lookup("odom", "laser", 2.5)[0] == "wait"
    assert tf.lookup("odom", "laser", 0.5)[0] == "gap"
    assert tf.lookup("odom", "nowhere", 1.5)[0] == "unknown"
    tf.add("odom", "base_link", 5.0, Pose2())
    assert tf.lookup("odom", "base_link", 3.0)[0] == "gap"  # a 3 s hole in odometry
    # out-of-order insertion
    tf.add("odom", "base_link", 1.5, Pose2(9.0, 0.0, 0.0))
    assert tf.lookup("odom", "base_link", 1.5)[1] == Pose2(9.0, 0.0, 0.0)
    # inverse direction
    st, q = tf.lookup("laser", "odom", 2.0)
    assert st == "ok" and q is not None
    back = tf.lookup("odom", "laser", 2.0)[1]
    assert back is not None and (back @ q).translation_norm() < 1e-9


def test_ingest_waits_for_odometry_and_orders() -> None:
    ing = ScanIngest(max_wait=10.0)
    ing.add_transform("base_link", "laser", 0.0, Pose2(0.1, 0.0, 0.0), static=True)
    ing.add_transform("odom", "base_link", 0.0, Pose2())
    ing.add_scan(_scan(0.3))
    ing.add_scan(_scan(0.1))  # out of order, still buffered
    ing.add_scan(_scan(0.1))  # duplicate
    assert ing.pop() is None and ing.pending == 2
    ing.add_transform("odom", "base_link", 0.5, Pose2(0.5, 0.0, 0.0))
    a, b = ing.pop(), ing.pop()
    assert a is not None and b is not None
    assert [a.record.timestamp, b.record.timestamp] == [0.1, 0.3]
    assert a.record.odom is not None and a.record.odom.x == pytest.approx(0.1)
    assert a.record.laser_offset.x == pytest.approx(0.1)
    ing.add_scan(_scan(0.2))  # older than one already released
    c = ing.counts
    assert (c["released"], c["duplicate"], c["late"]) == (2, 1, 1)


def test_ingest_tf_gap_and_timeout_never_lose_count() -> None:
    ing = ScanIngest(max_wait=0.5, max_gap=1.0)
    ing.add_transform("odom", "base_link", 0.0, Pose2())
    ing.add_transform("odom", "base_link", 5.0, Pose2(1.0, 0.0, 0.0))
    ing.add_scan(_scan(2.0), arrived=100.0)  # inside a 5 s hole
    ing.add_scan(_scan(6.0), arrived=100.0)  # no odometry after it yet
    ing.poll(now=100.1)
    assert ing.counts["tf_gap"] == 1
    r = ing.pop()
    assert r is not None and r.record.odom is None and not r.odom_ok
    ing.poll(now=101.0)
    assert ing.counts["no_odometry"] == 1
    r2 = ing.pop()
    assert r2 is not None and r2.record.timestamp == 6.0
    total = sum(ing.counts[k] for k in ("released", "no_odometry", "tf_gap", "late", "duplicate"))
    assert total == ing.counts["received"]


def test_ingest_malformed_counted() -> None:
    ing = ScanIngest()
    ing.add_scan_cdr(b"\x00\x01garbage")
    ing.add_tf_cdr(b"")
    ing.add_odometry_cdr(b"\x00\x01\x00\x00")
    assert ing.counts["malformed"] == 3 and len(ing.errors) == 3
