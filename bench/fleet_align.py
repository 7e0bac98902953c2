"""Many robots, one map: the Intel log cut into two robots, aligned map to map, scored.

``python bench/fleet_align.py [--end 3000] [--cut 1500]``: robot A maps scans ``0..cut-1``,
robot B scans ``cut..end-1``, each on its own; B's map is handed over turned and shifted by a
transform the aligner does not know; :func:`augmap.fleet.align.align_maps` places it. Prints one
JSON line per figure:

- ``fleet_align.relations``: the merged trajectory (A's poses, B's carried by the alignment) on
  the benchmark's relations, against one robot mapping scans ``0..end-1`` in the same run (the
  peer), as a ratio; and the same on the relations between the two robots' scans only;
- ``fleet_align.checks``: the verification of the found pose and of poses 0.5-3 m / 15-90 deg
  off (conflict, agreement; all the wrong ones must be rejected);
- ``fleet_align.time``: seconds of the search (with the load average).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--end", type=int, default=3000)
    ap.add_argument("--cut", type=int, default=1500)
    args = ap.parse_args()
    from augmap.datasets import dataset_path

    log_p = dataset_path("slam", "intel", "intel.clf.bz2")
    rel_p = dataset_path("slam", "intel", "intel.relations")
    if log_p is None or rel_p is None:
        print(json.dumps({"bench": "fleet_align", "skipped": "../shared/datasets is absent"}))
        return
    from augmap.fleet.align import align_maps, verify
    from augmap.fleet.compose import aligned_bbox, lattice_spec, sample_into
    from augmap.geometry import Pose2
    from augmap.grid.spec import GridSpec
    from augmap.link.live import RobotMapRenderer
    from augmap.slam.config import SlamConfig
    from augmap.slam.evaluate import evaluate_relations, read_relations
    from augmap.slam.logs import read_carmen
    from augmap.slam.mapper import Mapper

    scans = read_carmen(log_p)[: args.end]
    rel = read_relations(rel_p)

    def run(part: list) -> tuple:
        m = Mapper(SlamConfig())
        for s in part:
            m.add_scan(s)
        m.finish()
        out = RobotMapRenderer(SlamConfig()).render(m)
        assert out is not None
        return out[0], out[1], m.trajectory()

    sa, da, ta = run(scans[: args.cut])
    sb, db, tb = run(scans[args.cut :])
    _, _, ts = run(scans)
    hidden = Pose2(7.3, -4.1, math.radians(127))
    o = hidden @ Pose2(*sb.origin)
    qspec = GridSpec(sb.resolution, sb.width, sb.height, (o.x, o.y, o.yaw), "B/map")
    spec = lattice_spec([aligned_bbox(sa, Pose2())], sa.resolution, 1.0)
    ref = sample_into(spec, spec.full_window(), sa, da, Pose2())
    t0 = time.perf_counter()
    r = align_maps(spec, ref, qspec, db)
    dt = time.perf_counter() - t0
    base = {"end": args.end, "cut": args.cut, "loadavg": [round(v, 2) for v in os.getloadavg()]}
    merged = ta + [(k, r.pose @ hidden @ p) for k, p in tb]
    keys = {k for k, _ in merged}
    a_keys = {k for k, _ in ta}
    inside = [x for x in rel if x.t1 in keys and x.t2 in keys]
    cross = [x for x in inside if (x.t1 in a_keys) != (x.t2 in a_keys)]
    one, two = evaluate_relations(ts, inside), evaluate_relations(merged, inside)
    line = {
        "figure": "fleet_align.relations",
        **base,
        "accepted": r.accepted,
        "n": len(inside),
        "merged_m": round(two["trans_mean"], 4),
        "single_m": round(one["trans_mean"], 4),
        "ratio": round(two["trans_mean"] / one["trans_mean"], 3),
    }
    if cross:
        c1, c2 = evaluate_relations(ts, cross), evaluate_relations(merged, cross)
        line.update(
            {
                "cross_n": len(cross),
                "cross_merged_m": round(c2["trans_mean"], 4),
                "cross_single_m": round(c1["trans_mean"], 4),
            }
        )
    print(json.dumps(line))
    wrong = []
    for off in (
        Pose2(0.5, 0.5, 0.0),
        Pose2(1.0, 0.0, 0.0),
        Pose2(0.0, 0.0, math.radians(15)),
        Pose2(3.0, 2.0, math.pi / 2),
    ):
        v = verify(spec, ref, qspec, db, r.pose @ off)
        wrong.append({"passed": v.passed, "conflict": round(v.conflict, 3)})
    print(json.dumps({"figure": "fleet_align.checks", **base, "found": r.report(), "wrong": wrong}))
    print(json.dumps({"figure": "fleet_align.time", **base, "search_s": round(dt, 2)}))


if __name__ == "__main__":
    main()
