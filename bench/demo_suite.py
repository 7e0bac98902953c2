"""The demo on a suite of generated worlds: per-run figures and the worst case (JSON lines).

    python bench/demo_suite.py [N] [--kinds office,warehouse,classroom] [--jobs 2]

N (default 30) worlds, the kinds in turn, one seed each; every line is one JSON object: a run
(its figures and the targets it misses), the worst case of each kind, then of the suite, then
the wall time. Outputs go to bench-out/suite/.
"""

from __future__ import annotations

import json
import os
import sys
import time


def main(argv: list[str]) -> None:
    from augmap.sim.suite import plan_suite, run_suite

    n = int(argv[0]) if argv and not argv[0].startswith("--") else 30
    kinds = ["office", "warehouse", "classroom"]
    jobs = 2
    for i, a in enumerate(argv):
        if a == "--kinds":
            kinds = argv[i + 1].split(",")
        if a == "--jobs":
            jobs = int(argv[i + 1])
    t0 = time.perf_counter()
    res = run_suite(
        plan_suite(n, kinds), "bench-out/suite", None, jobs, lambda r: print(json.dumps(r))
    )
    for kind, worst in res["by_kind"].items():
        print(json.dumps({"kind": kind, "worst": worst}))
    print(json.dumps({"suite": n, "worst": res["worst"]}))
    load = os.getloadavg()[0]
    print(json.dumps({"suite_wall_s": round(time.perf_counter() - t0, 1), "load_1min": load}))


if __name__ == "__main__":
    main(sys.argv[1:])
