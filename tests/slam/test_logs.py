"""CARMEN reader: written files (plain, gz, bz2), bad lines, and the benchmark's real logs."""

from __future__ import annotations

import bz2
import gzip
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.slam.logs import read_carmen, valid_mask


def flaser(
    ranges: list[float],
    laser: tuple[float, float, float],
    odom: tuple[float, float, float],
    stamp: str,
) -> str:
    r = " ".join(f"{v:.2f}" for v in ranges)
    lx, ly, lt = laser
    ox, oy, ot = odom
    return (
        f"FLASER {len(ranges)} {r} {lx:.6f} {ly:.6f} {lt:.6f} {ox:.6f} {oy:.6f} {ot:.6f} "
        f"{stamp} nohost 0.1"
    )


def robotlaser(
    ranges: list[float],
    start: float,
    res: float,
    laser: tuple[float, float, float],
    robot: tuple[float, float, float],
    stamp: str,
    max_range: float = 81.9,
) -> str:
    r = " ".join(f"{v:.3f}" for v in ranges)
    return (
        f"ROBOTLASER1 0 {start:.6f} 3.141593 {res:.6f} {max_range:.6f} 0.010000 0 "
        f"{len(ranges)} "
        f"{r} 0 {laser[0]:.6f} {laser[1]:.6f} {laser[2]:.6f} {robot[0]:.6f} {robot[1]:.6f} "
        f"{robot[2]:.6f} 0.0 0.0 0.0 0.0 0.0 {stamp} host 0.5"
    )


LOG = "\n".join(
    [
        "# a comment",
        "PARAM robot_frontlaser_offset 0.0 nohost 0",
        "ODOM 0.000000 0.000000 0.000000 0.0 0.0 0.0 100.000000 nohost 0.0",
        flaser([1.0] * 90 + [81.83] * 90, (0, 0, 0), (0, 0, 0), "100.000100"),
        flaser([2.0] * 180, (0.5, 0, 0.1), (0.5, 0, 0.1), "100.000050"),  # time runs backwards
        flaser([3.0] * 180, (1.0, 0.2, 0.2), (1.0, 0.2, 0.2), "100.200000"),
        "",
    ]
)


@pytest.mark.parametrize("compress", ["plain", "gz", "bz2"])
def test_flaser_log_in_file_order(tmp_path: Path, compress: str) -> None:
    p = tmp_path / f"t.clf.{compress}"
    data = LOG.encode()
    if compress == "gz":
        p.write_bytes(gzip.compress(data))
    elif compress == "bz2":
        p.write_bytes(bz2.compress(data))
    else:
        p.write_bytes(data)
    log = read_carmen(p)
    assert len(log) == 3
    assert [s.timestamp_text for s in log] == ["100.000100", "100.000050", "100.200000"]
    s0 = log[0]
    assert s0.ranges.dtype == np.float32 and s0.n_beams == 180
    assert s0.angle_min == pytest.approx(-math.pi / 2)
    assert s0.angle_increment == pytest.approx(math.pi / 180)
    assert s0.range_max == pytest.approx(81.83)  # the saturated reading is the no-return
    hit, nor = valid_mask(s0)
    assert hit.sum() == 90 and nor.sum() == 90
    assert log[2].odom is not None and log[2].odom.x == pytest.approx(1.0)
    assert log[1].laser_offset.x == pytest.approx(0.0)
    assert log.odometry[0].line == 3
    assert log.params["robot_frontlaser_offset"] == "0.0"
    assert log.has_odometry


def test_robotlaser_offset_and_angles(tmp_path: Path) -> None:
    lines = []
    for i, start in enumerate([-1.570796, -1.566433, -1.562070]):
        x = 0.1 * i
        lines.append(
            robotlaser([5.0] * 181, start, 0.017453, (x + 0.22, 0, 0), (x, 0, 0), f"50.{i:06d}")
        )
    p = tmp_path / "r.log"
    p.write_text("\n".join(lines) + "\n")
    log = read_carmen(p)
    assert len(log) == 3
    assert log[1].angle_min == pytest.approx(-1.566433)
    assert log[0].laser_offset.x == pytest.approx(0.22, abs=1e-6)
    assert log[2].laser_pose is not None and log[2].laser_pose.x == pytest.approx(0.42, abs=1e-6)
    assert log[0].range_max == pytest.approx(81.9)
    assert log[0].source == "ROBOTLASER1"


def test_valid_mask_invalid_values(tmp_path: Path) -> None:
    p = tmp_path / "v.clf"
    p.write_text(
        flaser([0.0, 1.0, 81.83, float("inf")] + [1.0] * 176, (0, 0, 0), (0, 0, 0), "1.000000")
        + "\n"
    )
    s = read_carmen(p, range_max=81.83)[0]
    hit, nor = valid_mask(s)
    assert not hit[0] and not nor[0]  # <= range_min: neither
    assert hit[1]
    assert nor[2] and nor[3] and not hit[2] and not hit[3]


def test_bad_range_names_file_line_field(tmp_path: Path) -> None:
    p = tmp_path / "bad.clf"
    good = flaser([1.0] * 180, (0, 0, 0), (0, 0, 0), "1.000000")
    bad = good.replace(" 1.00 ", " x1.0 ", 1)
    p.write_text("\n".join([good, bad, good]) + "\n")
    with pytest.raises(InputError) as e:
        read_carmen(p)
    msg = str(e.value)
    assert str(p) in msg and ":2:" in msg and "range reading 0" in msg and "x1.0" in msg
    log = read_carmen(p, skip_bad_lines=True)
    assert len(log) == 2 and len(log.bad_lines) == 1 and log.bad_lines[0][0] == 2


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ("FLASER abc 1 2 3", "num_readings"),
        ("FLASER 3 1.0 2.0", "range readings"),
        ("FLASER 2 1.0 2.0 0 0 0 0 0 0", "fields"),
        ("FLASER 2 1.0 2.0 0 0 0 0 0 0 nan h 0", "ipc_timestamp"),
        ("FLASER 2 1.0 2.0 0 0 zero 0 0 0 5.0 h 0", "theta"),
        ("ROBOTLASER1 0 -1.57 3.14 0.0174 81.9 0.01 0 2 1.0 2.0 0 0 0 0 0 0 0", "fields"),
        ("ODOM 1 2", "theta"),
        ("FLASER -4 1.0", "num_readings"),
    ],
)
def test_malformed_lines(tmp_path: Path, line: str, field: str) -> None:
    p = tmp_path / "m.clf"
    p.write_text(flaser([1.0] * 180, (0, 0, 0), (0, 0, 0), "1.000000") + "\n" + line + "\n")
    with pytest.raises(InputError, match=rf"m\.clf:2: .*{field}"):
        read_carmen(p)
    assert len(read_carmen(p, skip_bad_lines=True).bad_lines) == 1


def test_no_scans_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "o.clf"
    p.write_text("ODOM 0 0 0 0 0 0 1.0 h 0\n")
    with pytest.raises(InputError, match="no laser scans"):
        read_carmen(p)
    with pytest.raises(InputError, match="no such file"):
        read_carmen(tmp_path / "absent.clf")
    with pytest.raises(InputError, match="unknown CARMEN laser message"):
        read_carmen(p, messages=("XLASER",))


def test_constant_odometry_means_none(tmp_path: Path) -> None:
    p = tmp_path / "c.clf"
    p.write_text(
        "\n".join(flaser([1.0] * 180, (0, 0, 0), (0, 0, 0), f"{i}.000000") for i in range(3)) + "\n"
    )
    log = read_carmen(p)
    assert not log.has_odometry and log[0].odom is None


def test_real_logs(dataset: Callable[..., Path]) -> None:
    intel = read_carmen(dataset("slam", "intel", "intel.clf.bz2"))
    assert len(intel) == 13631
    ts = np.array([s.timestamp for s in intel])
    assert int((np.diff(ts) < 0).sum()) == 631  # file order kept
    assert intel[0].timestamp_text == "976052857.337530"
    assert intel[0].range_max == pytest.approx(81.83)
    aces = read_carmen(dataset("slam", "aces", "aces.clf.bz2"))
    assert len(aces) == 7374 and aces[0].range_max == pytest.approx(50.0)
    hosp = read_carmen(dataset("slam", "fr-clinic", "fr-clinic_robotlaser.clf.bz2"))
    assert len(hosp) == 6917
    assert hosp[0].laser_offset.x == pytest.approx(0.22, abs=1e-4)
    assert {s.n_beams for s in hosp} == {180, 181}
    assert len({round(s.angle_min, 4) for s in hosp}) == 4
