"""Many robots, one map: the Intel log cut into two robots whose relative start is unknown.

Robot A maps scans 0-999, robot B scans 1000-1999, and B's map is handed over in a frame of
its own (turned and shifted by a transform the aligner does not know). The hub aligns B's map
to A's automatically; the merged trajectory (A's poses, and B's carried by the alignment) is
scored on the benchmark's relations against one robot mapping all 2000 scans in the same run.
A deliberately wrong pose, and a map of another building, are rejected.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from augmap.fleet.align import align_maps, verify
from augmap.fleet.compose import aligned_bbox, lattice_spec, sample_into
from augmap.fleet.hub import FleetHub
from augmap.geometry import Pose2
from augmap.grid.mapio import read_map
from augmap.grid.spec import GridSpec
from augmap.link import msgs
from augmap.link.live import RobotMapRenderer
from augmap.session import Session
from augmap.slam.config import SlamConfig
from augmap.slam.evaluate import evaluate_relations, read_relations
from augmap.slam.logs import read_carmen
from augmap.slam.mapper import Mapper

CUT, END = 1000, 2000
HIDDEN = Pose2(7.3, -4.1, math.radians(127))  # B's map frame as B reports it, unknown to the hub


def _map(scans: list[Any]) -> tuple[GridSpec, Any, list[tuple[str, Pose2]]]:
    m = Mapper(SlamConfig())
    for s in scans:
        m.add_scan(s)
    m.finish()
    out = RobotMapRenderer(SlamConfig()).render(m)
    assert out is not None
    spec, data, _ = out
    return spec, data, m.trajectory()


@pytest.fixture(scope="module")
def runs(dataset: Callable[..., Path]) -> dict[str, Any]:
    log = read_carmen(dataset("slam", "intel", "intel.clf.bz2"))
    rel = read_relations(dataset("slam", "intel", "intel.relations"))
    scans = log[:END]
    return {
        "A": _map(scans[:CUT]),
        "B": _map(scans[CUT:END]),
        "single": _map(scans),
        "relations": rel,
    }


def _hidden_frame(spec: GridSpec) -> GridSpec:
    o = HIDDEN @ Pose2(*spec.origin)
    return GridSpec(spec.resolution, spec.width, spec.height, (o.x, o.y, o.yaw), "B/map")


@pytest.mark.slow
def test_two_robots_aligned_automatically(runs: dict[str, Any]) -> None:
    (sa, da, ta), (sb, db, tb), (_, _, ts) = runs["A"], runs["B"], runs["single"]
    session = Session(GridSpec(0.05, 20, 20, (0.0, 0.0, 0.0)))
    hub = FleetHub(session, None, compose_period=0.0, auto_align=False)
    for aid in ("A", "B"):
        hub.handle("robot", aid, "info", msgs.string(json.dumps({"kind": "robot", "id": aid})))
    hub.handle("robot", "A", "map", msgs.occupancy_grid(da, sa, 1.0))
    hub.handle("robot", "B", "map", msgs.occupancy_grid(db, _hidden_frame(sb), 1.0))
    hub.compose()
    st = {a["id"]: a for a in hub.status()["agents"]}
    assert st["A"]["placed_by"] == "reference" and not st["B"]["placed"]
    assert hub.try_align(hub.agents[("robot", "B")])
    hub.compose()
    st = {a["id"]: a for a in hub.status()["agents"]}
    b = st["B"]
    assert b["placed_by"] == "auto" and b["alignment"]["accepted"], b
    assert b["owned_cells"] > 10_000
    place = Pose2(*b["placement"])
    merged = ta + [(k, place @ HIDDEN @ p) for k, p in tb]
    keys = {k for k, _ in merged}
    a_keys = {k for k, _ in ta}
    inside = [r for r in runs["relations"] if r.t1 in keys and r.t2 in keys]
    cross = [r for r in inside if (r.t1 in a_keys) != (r.t2 in a_keys)]
    assert len(inside) > 200 and cross
    one, two = evaluate_relations(ts, inside), evaluate_relations(merged, inside)
    # measured: 0.0178 m merged against 0.0200 m for the single robot (ratio 0.89)
    assert two["trans_mean"] <= 1.2 * one["trans_mean"], (one, two)
    # the relations between the two robots' scans carry the alignment's own error
    assert evaluate_relations(merged, cross)["trans_mean"] < 0.1


@pytest.mark.slow
def test_wrong_alignment_and_another_building_rejected(
    runs: dict[str, Any], dataset: Callable[..., Path]
) -> None:
    (sa, da, _), (sb, db, _) = runs["A"], runs["B"]
    spec = lattice_spec([aligned_bbox(sa, Pose2())], sa.resolution, 1.0)
    ref = sample_into(spec, spec.full_window(), sa, da, Pose2())
    qspec = _hidden_frame(sb)
    good = align_maps(spec, ref, qspec, db)
    assert good.accepted, good.report()
    for off in (Pose2(1.0, 0.0, 0.0), Pose2(0.0, 0.0, math.radians(15)), Pose2(3, 2, math.pi / 2)):
        v = verify(spec, ref, qspec, db, good.pose @ off)
        assert not v.passed and v.conflict > 0.25, (off, v)
    other = read_map(dataset("maps", "hbrs_brsu_c069", "map.yaml"))
    r = align_maps(spec, ref, other.spec, other.data)
    assert not r.accepted and r.reasons, r.report()
