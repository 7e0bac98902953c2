"""Beam insertion speed: 180-beam scans into a 2000 x 2000 grid (5 cm), numba vs plain numpy.

Prints one JSON line per figure: augmap's beams/s, the numpy peer's beams/s, and their ratio.
The peer is the straightforward vectorised approach: sample every beam at half-cell steps,
np.unique the cells per beam, np.add.at the log-odds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from augmap.grid.occupancy import OccupancyLayer
from augmap.grid.spec import GridSpec


def make_scans(
    n: int, rng: np.random.Generator, spec: GridSpec
) -> list[tuple[np.ndarray, np.ndarray]]:
    angles = np.linspace(-np.pi / 2, np.pi / 2, 180)
    w, h = spec.size_m
    scans = []
    for _ in range(n):
        origin = rng.uniform([15, 15], [w - 15, h - 15])
        yaw = rng.uniform(-np.pi, np.pi)
        r = rng.uniform(0.3, 12.0, 180)
        ends = origin + np.c_[r * np.cos(angles + yaw), r * np.sin(angles + yaw)]
        scans.append((origin, ends))
    return scans


def numpy_insert(
    logodds: np.ndarray,
    spec: GridSpec,
    origin: np.ndarray,
    ends: np.ndarray,
    l_free: float,
    l_occ: float,
    l_min: float,
    l_max: float,
) -> None:
    go = spec.world_to_grid(origin[None])[0]
    ge = spec.world_to_grid(ends)
    length = np.linalg.norm(ge - go, axis=1)
    steps = int(np.ceil(length.max() * 2)) + 1
    t = np.linspace(0.0, 1.0, steps)
    pts = go[None, None, :] + (ge - go)[:, None, :] * t[None, :, None]
    cells = np.floor(pts).astype(np.int64)
    beam = np.repeat(np.arange(len(ends)), steps)
    flat = cells.reshape(-1, 2)
    end_cells = np.floor(ge).astype(np.int64)
    is_end = (flat == end_cells[beam]).all(axis=1)
    key = beam * (spec.width * spec.height) + flat[:, 1] * spec.width + flat[:, 0]
    free_keys = np.unique(key[~is_end])
    idx = free_keys % (spec.width * spec.height)
    np.add.at(logodds.reshape(-1), idx, l_free)
    np.add.at(logodds.reshape(-1), end_cells[:, 1] * spec.width + end_cells[:, 0], l_occ)
    np.clip(logodds, l_min, l_max, out=logodds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scans", type=int, default=400)
    args = ap.parse_args()
    spec = GridSpec(0.05, 2000, 2000)
    rng = np.random.default_rng(0)
    scans = make_scans(args.scans, rng, spec)
    layer = OccupancyLayer(spec)
    layer.update_beams(scans[0][0], scans[0][1])  # compile / load the cache
    t0 = time.perf_counter()
    for origin, ends in scans:
        layer.update_beams(origin, ends)
    t_numba = time.perf_counter() - t0
    beams = 180 * len(scans)
    p = layer.params
    ref = np.zeros(spec.shape, np.float32)
    t0 = time.perf_counter()
    for origin, ends in scans:
        numpy_insert(ref, spec, origin, ends, p.l_free, p.l_occ, p.l_min, p.l_max)
    t_numpy = time.perf_counter() - t0
    ours = beams / t_numba
    peer = beams / t_numpy
    print(
        json.dumps(
            {
                "bench": "raytrace.beams_per_s",
                "value": round(ours),
                "unit": "beams/s",
                "peer": "numpy sampled traversal",
                "peer_value": round(peer),
                "ratio": round(ours / peer, 2),
                "grid": "2000x2000",
                "beams_per_scan": 180,
                "scans": len(scans),
            }
        )
    )
    print(
        json.dumps(
            {
                "bench": "raytrace.scan_insert_ms",
                "value": round(1000 * t_numba / len(scans), 4),
                "unit": "ms/scan",
                "peer": "numpy sampled traversal",
                "peer_value": round(1000 * t_numpy / len(scans), 4),
                "ratio": round(t_numba / t_numpy, 4),
            }
        )
    )


if __name__ == "__main__":
    main()
