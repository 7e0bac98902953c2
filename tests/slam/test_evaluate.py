"""Relation metric, timestamp matching, TUM files and their bad-input errors."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.slam.evaluate import (
    Relation,
    evaluate_relations,
    read_relations,
    read_tum,
    stamp_us,
    write_tum,
)


def test_stamp_us_exact() -> None:
    assert stamp_us("976052857.337530") == 976052857337530
    assert stamp_us("90.2396") == 90239600
    assert stamp_us("1.0000005") == 1000001
    assert stamp_us("12") == 12_000_000
    with pytest.raises(ValueError):
        stamp_us("1.2.3")


def _traj(n: int, seed: int = 0) -> list[tuple[str, Pose2]]:
    rng = np.random.default_rng(seed)
    out = []
    p = Pose2()
    for i in range(n):
        p = p @ Pose2(
            0.2 + 0.05 * rng.standard_normal(),
            0.02 * rng.standard_normal(),
            0.1 * rng.standard_normal(),
        )
        out.append((f"{100 + 0.1 * i:.6f}", p))
    return out


def _relations(traj: list[tuple[str, Pose2]], pairs: list[tuple[int, int]]) -> list[Relation]:
    return [Relation(traj[a][0], traj[b][0], traj[a][1].between(traj[b][1]), 0) for a, b in pairs]


def test_perfect_trajectory_scores_zero() -> None:
    tr = _traj(50)
    rel = _relations(tr, [(i, i + 3) for i in range(40)])
    r = evaluate_relations(tr, rel)
    assert r["n"] == 40 and r["missing"] == 0
    assert r["trans_mean"] < 1e-9 and r["rot_mean"] < 1e-6


def test_known_perturbation() -> None:
    tr = _traj(30)
    rel = _relations(tr, [(5, 6)])
    # move pose 6 by 3 cm sideways in its own frame and by 2 degrees
    t6, p6 = tr[6]
    tr2 = list(tr)
    tr2[6] = (t6, p6 @ Pose2(0.0, 0.03, math.radians(2.0)))
    r = evaluate_relations(tr2, rel)
    assert r["trans_mean"] == pytest.approx(0.03, abs=1e-9)
    assert r["rot_mean"] == pytest.approx(2.0, abs=1e-9)
    assert r["trans2_mean"] == pytest.approx(0.0009, abs=1e-12)
    assert r["rot2_mean"] == pytest.approx(4.0, abs=1e-9)
    # Cartographer's composition differs by about |yaw err| x |t| on this relation
    assert r["carto_trans_mean"] != pytest.approx(r["trans_mean"], abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.0, 3.0))
def test_error_is_invariant_to_a_global_transform(x: float, y: float, yaw: float) -> None:
    tr = _traj(20, seed=3)
    noisy = [(t, p @ Pose2(0.01 * i % 0.03, 0.0, 0.001 * i)) for i, (t, p) in enumerate(tr)]
    rel = _relations(tr, [(i, i + 2) for i in range(15)])
    g = Pose2(x, y, yaw)
    moved = [(t, g @ p) for t, p in noisy]
    a = evaluate_relations(noisy, rel)
    b = evaluate_relations(moved, rel)
    assert a["trans_mean"] == pytest.approx(b["trans_mean"], abs=1e-9)
    assert a["rot_mean"] == pytest.approx(b["rot_mean"], abs=1e-7)


def test_timestamp_matching_exact_nearest_and_missing() -> None:
    # two scans 0.4 ms apart: exact keys pick the right one; rounding to ms could not.
    tr = [
        ("10.000000", Pose2(0, 0, 0)),
        ("10.000400", Pose2(0.05, 0, 0)),
        ("11.000000", Pose2(1.0, 0, 0)),
    ]
    rel = [Relation("10.000400", "11.000000", Pose2(0.95, 0, 0), 0)]
    assert evaluate_relations(tr, rel)["trans_mean"] == pytest.approx(0.0, abs=1e-12)
    # nearest within 1 ms: 10.000350 -> 10.000400 (not 10.000000)
    rel2 = [Relation("10.000350", "11.000000", Pose2(0.95, 0, 0), 0)]
    assert evaluate_relations(tr, rel2)["trans_mean"] == pytest.approx(0.0, abs=1e-12)
    rel3 = [Relation("10.002000", "11.000000", Pose2(0.95, 0, 0), 0)]
    r = evaluate_relations(tr, rel3)
    assert r["n"] == 0 and r["missing"] == 1


def test_tum_roundtrip(tmp_path: Path) -> None:
    tr = _traj(10)
    p = write_tum(tmp_path / "t.txt", tr)
    back = read_tum(p)
    assert [t for t, _ in back] == [t for t, _ in tr]
    for (_, a), (_, b) in zip(tr, back, strict=True):
        assert a.x == pytest.approx(b.x, abs=1e-6)
        assert math.isclose(math.cos(a.yaw - b.yaw), 1.0, abs_tol=1e-12)
    first = p.read_text().splitlines()[0].split()
    assert len(first) == 8 and first[0] == "100.000000"


def test_bad_relations_and_tum_files(tmp_path: Path) -> None:
    p = tmp_path / "r.relations"
    p.write_text("# header\n1.0 2.0 0.1 0 0 0 0 0.1\n1.0 2.0 0.1 0 0 zero 0 0.1\n")
    with pytest.raises(InputError, match=r"r\.relations:3: field roll is 'zero', not a number"):
        read_relations(p)
    p.write_text("1.0 2.0 0.1\n")
    with pytest.raises(InputError, match=r":1: a relation has 8 fields .* this line has 3"):
        read_relations(p)
    p.write_text("# only a comment\n")
    with pytest.raises(InputError, match="no relations"):
        read_relations(p)
    t = tmp_path / "t.txt"
    t.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 0\n")
    with pytest.raises(
        InputError, match=r"t\.txt:2: the orientation quaternion qx qy qz qw is all zeros"
    ):
        read_tum(t)
    t.write_text("1.0 0 0 0 0 0 nan 1\n")
    with pytest.raises(InputError, match=r":1: field qz"):
        read_tum(t)
    with pytest.raises(InputError, match="the trajectory has no poses"):
        evaluate_relations([], [])


def test_real_relation_files(dataset: Callable[..., Path]) -> None:
    intel = read_relations(dataset("slam", "intel", "intel.relations"))
    assert len(intel) == 2984
    hosp = read_relations(dataset("slam", "fr-clinic", "fr-clinic.relations"))
    assert len(hosp) == 2820  # the '#' header line is skipped
