"""Merge + costmap benchmark: a 4000 x 4000 map (200 m at 5 cm), full and incremental.

Figures (one JSON line each):

- ``merge_full_4000``: merge of five layers + nav2 inflation (r = 0.22 m, 0.55 m) + keep-out on
  the whole grid (numba kernels), against the whole-grid numpy recomputation (``np.select``
  merge + ``scipy.ndimage.distance_transform_edt`` inflation) as the peer. Target <= 100 ms.
- ``edit_1m2_latency``: one 1 m x 1 m polygon edit through ``Session.apply_edits`` (validation,
  edit raster, merge and costmap of the dirty window only), median over many edits, against the
  same whole-grid numpy recomputation. Target <= 5 ms.
- ``edit_1m2_latency_durable``: the same with the SQLite store (WAL, synchronous=FULL).
- ``undo_latency``: one undo (window repaint + recompute), no store.

Both implementations are checked to produce identical maps before timing.
Usage: ``python bench/merge.py [--size 4000] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from augmap.grid.spec import GridSpec
from augmap.merge.costmap import CostmapParams, build_costmap, merge_costmap
from augmap.merge.policy import Layers
from augmap.session import Session

RES = 0.05
PARAMS = CostmapParams(robot_radius=0.22, inflation_radius=0.55)


def building(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A floor plan: rooms on a grid with doors, furniture, unknown outside; HMD, edits, objects."""
    rng = np.random.default_rng(seed)
    robot = np.full((n, n), -1, dtype=np.int8)
    m = n // 20
    robot[m : n - m, m : n - m] = 0
    room = 160  # 8 m rooms
    for k in range(m, n - m + 1, room):
        robot[k : k + 3, m : n - m] = 100
        robot[m : n - m, k : k + 3] = 100
    for k in range(m, n - m, room):  # doors
        for j in range(m, n - m, room):
            robot[k : k + 3, j + 60 : j + 80] = 0
            robot[j + 60 : j + 80, k : k + 3] = 0
    boxes = rng.integers(m, n - m - 20, size=(n // 4, 2))
    sizes = rng.integers(4, 20, size=(n // 4, 2))
    for (y, x), (h, _w) in zip(boxes, sizes, strict=True):
        robot[y : y + h, x : x + 2] = 100  # furniture edges seen by the LiDAR
    robot[rng.random((n, n)) < 0.0005] = 100  # scan noise
    hmd = np.full((n, n), -1, dtype=np.int8)
    for (y, x), (h, w) in zip(boxes[::3], sizes[::3], strict=True):
        hmd[y : y + h, x : x + w] = 100  # table tops the headset sees
        hmd[y + h : y + h + 10, x : x + w] = 0
    edits = np.zeros((n, n), dtype=np.uint8)
    for y, x in rng.integers(m, n - m - 40, size=(200, 2)):
        edits[y : y + 20, x : x + 20] = rng.integers(1, 4)
    objects = np.full((n, n), -1, dtype=np.int8)
    for y, x in rng.integers(m, n - m - 30, size=(100, 2)):
        objects[y : y + 16, x : x + 24] = 100
    dynamic = np.full((n, n), -1, dtype=np.int8)
    for y, x in rng.integers(m, n - m - 10, size=(5, 2)):
        dynamic[y : y + 8, x : x + 8] = 100
    keep = np.zeros((n, n), dtype=bool)
    for y, x in rng.integers(m, n - m - 60, size=(20, 2)):
        keep[y : y + 60, x : x + 60] = True
    return {
        "robot": robot,
        "hmd": hmd,
        "edits": edits,
        "objects": objects,
        "dynamic": dynamic,
        "keepout": keep,
    }


def numpy_merge(L: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The default policy as whole-grid numpy expressions (the peer)."""

    def occ(a: np.ndarray) -> np.ndarray:
        return (a >= 65) & (a <= 100)

    def free(a: np.ndarray) -> np.ndarray:
        return (a >= 0) & (a <= 25)

    r, h, o, d, e = L["robot"], L["hmd"], L["objects"], L["dynamic"], L["edits"]
    conds = [e == 1, e == 2, e == 3, occ(r), occ(h), occ(o), occ(d), free(r), free(h), free(o)]
    aug = np.select(conds, [0, 100, -1, 100, 100, 100, 100, 0, 0, 0], -1).astype(np.int8)
    prov = np.select(conds, [3, 3, 3, 1, 2, 4, 5, 1, 2, 4], 0).astype(np.uint8)
    return aug, prov


def peer_full(L: dict[str, np.ndarray], spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    aug, _ = numpy_merge(L)
    cost = build_costmap(
        aug,
        spec,
        PARAMS,
        keepout=L["keepout"],
        obstacles=L["dynamic"] == 100,
        backend="scipy",
    )
    return aug, cost


def ours_full(
    L: dict[str, np.ndarray], spec: GridSpec, aug: np.ndarray, prov: np.ndarray
) -> np.ndarray:
    return merge_costmap(
        spec,
        aug,
        prov,
        Layers(L["robot"], L["hmd"], L["edits"], L["objects"], L["dynamic"]),
        "default",
        None,
        PARAMS,
        keepout=L["keepout"],
        obstacles=L["dynamic"] == 100,
        backend="numba",
    )


def timed(f: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(best wall time, best thread CPU time) over the repeats (s)."""
    ts, cs = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        c0 = time.thread_time()
        f()
        cs.append(time.thread_time() - c0)
        ts.append(time.perf_counter() - t0)
    return min(ts), min(cs)


def emit(
    bench: str, value: float, unit: str, peer: str, peer_value: float | None, **extra: object
) -> None:
    line: dict[str, object] = {"bench": bench, "value": round(value, 3), "unit": unit, "peer": peer}
    if peer_value is not None:
        line["peer_value"] = round(peer_value, 3)
        line["ratio"] = round(peer_value / value, 2) if value > 0 else None
    line.update(extra)
    print(json.dumps(line), flush=True)


def edit_latencies(session: Session, rng: np.random.Generator, count: int) -> list[float]:
    x0, y0, x1, y1 = session.spec.bbox()
    out = []
    for _ in range(count):
        x = float(rng.uniform(x0 + 20, x1 - 21))
        y = float(rng.uniform(y0 + 20, y1 - 21))
        edit = {
            "op": "polygon",
            "action": "occupy",
            "points": [[x, y], [x + 1.0, y], [x + 1.0, y + 1.0], [x, y + 1.0]],
        }
        t0 = time.perf_counter()
        session.apply_edits([edit], author="bench")
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--edits", type=int, default=60)
    args = ap.parse_args()
    n = args.size
    spec = GridSpec(RES, n, n)
    print(f"building a {n} x {n} map ...", file=sys.stderr)
    L = building(n)
    aug = np.empty((n, n), np.int8)
    prov = np.empty((n, n), np.uint8)
    # warm-up (numba caches) and equality check of the two implementations
    cost = ours_full(L, spec, aug, prov)
    p_aug, p_cost = peer_full(L, spec)
    if not (np.array_equal(aug, p_aug) and np.array_equal(cost, p_cost)):
        raise SystemExit("ours and the numpy peer disagree")
    t_ours, c_ours = timed(lambda: ours_full(L, spec, aug, prov), args.repeats)
    t_peer, _ = timed(lambda: peer_full(L, spec), max(1, args.repeats // 2))
    emit(
        f"merge_full_{n}",
        t_ours * 1e3,
        "ms",
        "numpy np.select merge + scipy EDT inflation",
        t_peer * 1e3,
        cells=n * n,
        cpu_ms=round(c_ours * 1e3, 3),
        target_ms=100,
        load_avg=round(os.getloadavg()[0], 2),
    )

    print("session edits ...", file=sys.stderr)
    s = Session(spec, costmap=PARAMS)
    s.set_robot_map(L["robot"])
    s.set_hmd_layer(L["hmd"])
    rng = np.random.default_rng(1)
    edit_latencies(s, rng, 5)  # warm-up
    lat = edit_latencies(s, rng, args.edits)
    s.check_consistency()
    emit(
        "edit_1m2_latency",
        statistics.median(lat) * 1e3,
        "ms",
        "whole-grid numpy recomputation",
        t_peer * 1e3,
        p90_ms=round(float(np.percentile(lat, 90)) * 1e3, 3),
        target_ms=5,
    )
    undo = []
    for _ in range(min(30, args.edits)):
        t0 = time.perf_counter()
        s.undo()
        undo.append(time.perf_counter() - t0)
    emit(
        "undo_latency",
        statistics.median(undo) * 1e3,
        "ms",
        "whole-grid numpy recomputation",
        t_peer * 1e3,
    )
    del s
    with tempfile.TemporaryDirectory() as d:
        sd = Session(spec, db=Path(d) / "bench.sqlite", costmap=PARAMS)
        sd.set_robot_map(L["robot"])
        edit_latencies(sd, rng, 3)
        lat_d = edit_latencies(sd, rng, max(10, args.edits // 2))
        sd.close()
    emit(
        "edit_1m2_latency_durable",
        statistics.median(lat_d) * 1e3,
        "ms",
        "whole-grid numpy recomputation",
        t_peer * 1e3,
        store="sqlite wal synchronous=FULL",
    )


if __name__ == "__main__":
    main()
