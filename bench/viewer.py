"""Foxglove live server benchmark: how fast a map change reaches a Foxglove client.

Figures (one JSON line each), for grids of 1000 x 1000 and 4000 x 4000 cells (5 cm):

- ``foxglove.update_latency_<n>``: a 1 m x 1 m edit applied to the session until a client
  speaking the Foxglove WebSocket protocol has received and decoded the ``/augmap/map_update``
  window (median and p95 over repeats). Target for 4000 x 4000: <= 100 ms. Peer: the time the
  session itself takes for the edit (merge and costmap of the dirty window), as the ratio
  ``latency / session``.
- ``foxglove.full_grid_<n>``: the same until the next whole ``/augmap/map`` grid (five fields per
  cell) has arrived and decoded, with its size in bytes.

Usage: ``python bench/viewer.py [--sizes 1000 4000] [--repeats 10]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.viewer.fgclient import FoxgloveClient

from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams
from augmap.session import Session
from augmap.viewer.live import FoxgloveLive


def bench(n: int, repeats: int) -> list[dict[str, object]]:
    spec = GridSpec(0.05, n, n, (0.0, 0.0, 0.0))
    s = Session(spec, costmap=CostmapParams(robot_radius=0.22, inflation_radius=0.55))
    robot = np.zeros(spec.shape, dtype=np.int8)
    robot[:: n // 10, :] = 100
    s.set_robot_map(robot)
    live = FoxgloveLive(s, port=0, rate_hz=100, full_interval=0.5)
    c = FoxgloveClient(f"ws://127.0.0.1:{live.port}", timeout=60)
    lat, full, sess = [], [], []
    size = 0
    try:
        gsub = c.subscribe("/augmap/map")
        usub = c.subscribe("/augmap/map_update")
        c.wait_message(gsub, timeout=120)
        rng = np.random.default_rng(0)
        for _ in range(repeats):
            time.sleep(0.6)  # the whole-map interval has passed: measure from a quiet state
            c.messages.clear()
            x, y = rng.uniform(2.0, n * 0.05 - 2.0, 2)
            edit = {"op": "rectangle", "action": "occupy", "points": [[x, y], [x + 1, y + 1]]}
            t0 = time.perf_counter()
            s.apply_edits([edit])
            t1 = time.perf_counter()
            c.wait_message(usub, timeout=300)
            t2 = time.perf_counter()
            g = c.wait_message(gsub, timeout=600)  # whole maps are duty-bounded
            t3 = time.perf_counter()
            size = len(g.data)
            sess.append(t1 - t0)
            lat.append(t2 - t0)
            full.append(t3 - t0)
    finally:
        c.close()
        live.close()
        s.close()

    def p95(v: list[float]) -> float:
        return float(np.percentile(v, 95))

    med_s = statistics.median(sess)
    return [
        {
            "bench": f"foxglove.update_latency_{n}",
            "value": round(statistics.median(lat) * 1e3, 2),
            "p95": round(p95(lat) * 1e3, 2),
            "unit": "ms",
            "peer": "session edit (merge + costmap of the window)",
            "peer_value": round(med_s * 1e3, 2),
            "ratio": round(statistics.median(lat) / med_s, 2),
            "target_ms": 100 if n >= 4000 else None,
            "load_avg": [round(v, 1) for v in os.getloadavg()],
        },
        {
            "bench": f"foxglove.full_grid_{n}",
            "value": round(statistics.median(full) * 1e3, 2),
            "p95": round(p95(full) * 1e3, 2),
            "unit": "ms",
            "bytes": size,
            "note": "includes waiting for the 0.5 s whole-map interval",
        },
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000])
    ap.add_argument("--repeats", type=int, default=10)
    a = ap.parse_args()
    for n in a.sizes:
        try:
            rows = bench(n, a.repeats)
        except AssertionError as e:  # a client that never got its message: say so, go on
            rows = [{"bench": f"foxglove.update_latency_{n}", "value": None, "error": str(e),
                     "load_avg": [round(v, 1) for v in os.getloadavg()]}]  # fmt: skip
        for row in rows:
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
