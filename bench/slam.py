"""SLAM benchmark on the Freiburg/Radish logs: relation error, speed and memory vs published peers.

Usage::

    .venv/bin/python bench/slam.py [--dataset intel|aces|fr-clinic|fr079|all] [--max-scans N]
        [--set FIELD=VALUE ...]              # a config change (flat or dotted names)
        [--leave-one-out FIELD=V1,V2,...]    # the generalisation check (below)
        [--bags]                             # also read the ROS 1 bags: speed, equality

Prints one JSON line per log: ``value`` is the mean translational relation error (m) and
``ratio`` = value / target, the target being Cartographer's published figure; the line also
carries rotation error, the loop-closure report, wall and CPU time, the real-time factor (log
duration / wall time, and / CPU time: on a shared machine the CPU figure is the one that
carries over to an idle one), the machine load, peak resident memory, and every published
figure with its ratio. Each log runs in its own process so peak memory is per log. A summary
table follows on stderr.

``--leave-one-out FIELD=V1,V2,...`` runs every log with each value, then for each log chooses
the value that is best on the *other* logs (the smallest worst-case error / target) and reports
whether the held-out log meets its target with it: a default may change only when this holds
for every log. ``--leave-one-out-from FIELD FILE...`` gives the same summary from saved lines
(runs made one at a time with ``--set FIELD=V``; lines without FIELD ran the default).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

DATASETS = {
    "intel": ("slam/intel/intel.clf.bz2", "slam/intel/intel.relations"),
    "aces": ("slam/aces/aces.clf.bz2", "slam/aces/aces.relations"),
    "fr-clinic": (
        "slam/fr-clinic/fr-clinic_robotlaser.clf.bz2",
        "slam/fr-clinic/fr-clinic.relations",
    ),
    "fr079": ("slam/fr079/fr079.clf.bz2", "slam/fr079/fr079.relations"),
}
BAGS = {"intel": "slam/bags/intel.clf2bag.bag", "aces": "slam/bags/aces.clf2bag.bag"}
# Published mean translational / rotational errors (SOURCES.md): m, deg.
PEERS = {
    "intel": {
        "gmapping": (0.070, None),
        "graph_mapping": (0.031, 1.3),
        "cartographer": (0.0229, 0.453),
    },
    "aces": {
        "gmapping": (0.060, None),
        "graph_mapping": (0.044, 0.4),
        "cartographer": (0.0375, 0.373),
    },
    "fr-clinic": {
        "gmapping": (0.637, None),
        "graph_mapping": (0.143, 0.9),
        "cartographer": (0.1078, 0.747),
    },
    "fr079": {
        "gmapping": (0.061, None),
        "graph_mapping": (0.056, None),
        "cartographer": (0.0452, 0.538),
    },
}
TARGET_PEER = "cartographer"
CARTO_RTF = {"intel": 15.0, "aces": 33.0, "fr-clinic": 482.0, "fr079": 17.0}


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _changes(sets: list[str]) -> dict[str, Any]:
    out = {}
    for s in sets:
        k, sep, v = s.partition("=")
        if not sep:
            raise SystemExit(f"--set {s!r}: expected FIELD=VALUE")
        out[k] = _parse_value(v)
    return out


def run_one(name: str, max_scans: int | None, changes: dict[str, Any]) -> dict[str, Any]:
    from augmap.datasets import dataset_path
    from augmap.slam.config import SlamConfig
    from augmap.slam.evaluate import evaluate_relations, read_relations
    from augmap.slam.logs import read_carmen
    from augmap.slam.run import run_mapper

    log_rel, rel_rel = DATASETS[name]
    lp, rp = dataset_path(*log_rel.split("/")), dataset_path(*rel_rel.split("/"))
    if lp is None or rp is None:
        return {"bench": f"slam.{name}", "skipped": "dataset absent (../shared/datasets)"}
    cfg = SlamConfig().replace(**changes) if changes else SlamConfig()
    t0 = time.perf_counter()
    log = read_carmen(lp)
    read_s = time.perf_counter() - t0
    rel = read_relations(rp)
    scans = log.scans[:max_scans] if max_scans else log.scans
    cpu0 = time.process_time()
    mapper, stats = run_mapper(scans, cfg)
    cpu = time.process_time() - cpu0
    traj = mapper.trajectory("robot")
    if max_scans:
        keys = {t for t, _ in traj}
        rel = [r for r in rel if r.t1 in keys and r.t2 in keys]
    res = evaluate_relations(traj, rel)
    res_laser = evaluate_relations(mapper.trajectory("laser"), rel)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    tm = float(res["trans_mean"])
    peers = {}
    for peer, (pt, pr) in PEERS[name].items():
        peers[peer] = {
            "trans_mean": pt,
            "ratio": round(tm / pt, 3),
            "rot_mean": pr,
            "rot_ratio": round(float(res["rot_mean"]) / pr, 3) if pr else None,
        }
    rtf = stats["realtime_factor"]
    target = PEERS[name][TARGET_PEER][0]
    rep = stats["report"]
    return {
        "bench": f"slam.{name}.trans_mean",
        "value": round(tm, 5),
        "unit": "m",
        "peer": TARGET_PEER,
        "target": target,
        "ratio": round(tm / target, 3),
        "meets_target": bool(tm <= target and res["missing"] == 0),
        "trans_std": round(float(res["trans_std"]), 5),
        "rot_mean": round(float(res["rot_mean"]), 4),
        "rot_std": round(float(res["rot_std"]), 4),
        "trans2_mean": round(float(res["trans2_mean"]), 6),
        "rot2_mean": round(float(res["rot2_mean"]), 4),
        "carto_form_trans_mean": round(float(res["carto_trans_mean"]), 5),
        "laser_frame_trans_mean": round(float(res_laser["trans_mean"]), 5),
        "relations": res["n"],
        "missing": res["missing"],
        "scans": stats["scans"],
        "inserted": stats["inserted"],
        "loop_closures": stats["loop_closures"],
        "loop_closures_removed": rep["loop_closures_removed"],
        "loop_matches_ambiguous": rep["loop_matches_ambiguous"],
        "loop_matches_inconsistent": rep["loop_matches_inconsistent"],
        "odometry_rejected": rep["odometry_rejected"]["count"],
        "scans_heading_from_odometry": stats["scans_heading_from_odometry"],
        "largest_correction": rep["largest_correction"],
        "warnings": rep["warnings"],
        "wall_s": stats["wall_s"],
        "cpu_s": round(cpu, 2),
        "read_s": round(read_s, 2),
        "realtime_factor": rtf,
        "realtime_factor_cpu": round(stats["log_duration_s"] / cpu, 2) if cpu > 0 else None,
        "load_1min": round(os.getloadavg()[0], 2),
        "realtime_factor_peer": {
            "cartographer_6core": CARTO_RTF[name],
            "ratio": round(float(rtf or 0) / CARTO_RTF[name], 3),
        },
        "peak_rss_mb": round(peak_mb, 1),
        "timing_s": stats["timing_s"],
        "config_changes": changes,
        "peers": peers,
    }


def bag_one(name: str) -> dict[str, Any]:
    """Read a log's ROS 1 bag and its CARMEN file: speed of each and whether the scans agree."""
    import numpy as np

    from augmap.datasets import dataset_path
    from augmap.slam.bags import read_bag
    from augmap.slam.logs import read_carmen

    bp, lp = dataset_path(*BAGS[name].split("/")), dataset_path(*DATASETS[name][0].split("/"))
    if bp is None or lp is None:
        return {"bench": f"slam.bag.{name}", "skipped": "dataset absent (../shared/datasets)"}
    t0 = time.perf_counter()
    b = read_bag(bp).scans
    tb = time.perf_counter() - t0
    t0 = time.perf_counter()
    c = read_carmen(lp).scans
    tc = time.perf_counter() - t0
    same = len(b) == len(c) and all(
        np.array_equal(x.ranges, y.ranges)
        and x.odom is not None
        and y.odom is not None
        and x.odom.between(y.odom).translation_norm() < 1e-9
        and abs(x.angle_increment - y.angle_increment) < 1e-7
        for x, y in zip(b, c, strict=False)
    )
    return {
        "bench": f"slam.bag.{name}.read_scans_per_s",
        "value": round(len(b) / tb, 1),
        "unit": "scans/s",
        "peer": "carmen_reader",
        "ratio": round((len(b) / tb) / (len(c) / tc), 3),
        "bag_read_s": round(tb, 2),
        "carmen_read_s": round(tc, 2),
        "scans": len(b),
        "bag_mb": round(bp.stat().st_size / 2**20, 2),
        "same_scans_as_carmen": bool(same),
        "load_1min": round(os.getloadavg()[0], 2),
    }


def _child(name: str, max_scans: int | None, sets: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--dataset", name, "--child"]
    if max_scans:
        cmd += ["--max-scans", str(max_scans)]
    for s in sets:
        cmd += ["--set", s]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        return {"bench": f"slam.{name}", "error": out.stderr.strip()[-500:]}
    line: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return line


def _table(rows: list[dict[str, Any]]) -> None:
    print(
        f"{'log':10} {'augmap (m)':>11} {'target (m)':>11} {'ratio':>6} {'missing':>8} "
        f"{'loops':>6} {'RTF wall':>9} {'RTF cpu':>8}",
        file=sys.stderr,
    )
    for r in rows:
        if "value" not in r:
            print(f"{r.get('bench')}: {r.get('skipped') or r.get('error')}", file=sys.stderr)
            continue
        name = r["bench"].split(".")[1]
        print(
            f"{name:10} {r['value']:11.4f} {r['target']:11.4f} {r['ratio']:6.2f} "
            f"{r['missing']:8d} {r['loop_closures']:6d} {r['realtime_factor']:9.1f} "
            f"{r['realtime_factor_cpu']:8.1f}",
            file=sys.stderr,
        )


def _default_of(field: str) -> Any:
    from augmap.slam.config import FLAT_KEYS, SlamConfig

    cfg = SlamConfig()
    if "." in field:
        sec, _, name = field.partition(".")
        return getattr(getattr(cfg, sec), name)
    sec, name = FLAT_KEYS[field]
    return getattr(getattr(cfg, sec), name)


def _held_out(
    field: str, vals: list[Any], names: list[str], ratio: dict[tuple[str, int], float]
) -> Iterator[dict[str, Any]]:
    """For each log: the value best on the *other* logs (smallest worst error / target) and how
    the held-out log fares with it. When the other logs cannot tell several values apart (the
    same worst ratio), the held-out log is judged by the worst of them: the others do not
    choose for it."""
    for held in names:
        others = [n for n in names if n != held]
        worst = [max(ratio[(n, i)] for n in others) for i in range(len(vals))]
        best = min(worst)
        tied = [i for i in range(len(vals)) if worst[i] <= best + 1e-9]
        pick = max(tied, key=lambda i: ratio[(held, i)])
        yield {
            "bench": f"slam.leave_one_out.{held}",
            "field": field,
            "chosen_on": others,
            "chosen": [vals[i] for i in tied] if len(tied) > 1 else vals[pick],
            "undetermined": len(tied) > 1,
            "others_worst_ratio": round(best, 3),
            "value": round(ratio[(held, pick)], 3),
            "unit": "error / target",
            "meets_target": ratio[(held, pick)] <= 1.0,
            "per_value": {json.dumps(v): round(ratio[(held, i)], 3) for i, v in enumerate(vals)},
        }


def _ratio_of(r: dict[str, Any]) -> float:
    ok = "value" in r and r.get("missing") == 0
    return float(r["ratio"]) if ok else float("inf")


def leave_one_out(names: list[str], spec: str, max_scans: int | None, sets: list[str]) -> None:
    field, sep, values = spec.partition("=")
    if not sep or not values:
        raise SystemExit("--leave-one-out: expected FIELD=V1,V2,...")
    vals = [_parse_value(v) for v in values.split(",")]
    ratio: dict[tuple[str, int], float] = {}
    for i, v in enumerate(vals):
        for name in names:
            r = _child(name, max_scans, [*sets, f"{field}={json.dumps(v)}"])
            r["leave_one_out"] = {"field": field, "value": v}
            print(json.dumps(r), flush=True)
            ratio[(name, i)] = _ratio_of(r)
    for row in _held_out(field, vals, names, ratio):
        print(json.dumps(row), flush=True)


def leave_one_out_from(field: str, files: list[str]) -> None:
    """The leave-one-out summary from saved benchmark lines (one run per log and value; a line
    whose ``config_changes`` lacks ``field`` ran the default)."""
    default = _default_of(field)
    runs: dict[tuple[str, str], dict[str, Any]] = {}
    for f in files:
        for line in Path(f).read_text(encoding="utf-8").splitlines():
            if not line.startswith("{"):
                continue
            r = json.loads(line)
            parts = str(r.get("bench", "")).split(".")
            if len(parts) != 3 or parts[0] != "slam" or parts[2] != "trans_mean":
                continue
            v = r.get("config_changes", {}).get(field, default)
            runs[(parts[1], json.dumps(v))] = r
    names = sorted({n for n, _ in runs})
    keys = sorted({v for _, v in runs}, key=json.loads)
    keys = [k for k in keys if all((n, k) in runs for n in names)]
    if len(keys) < 2:
        raise SystemExit(f"--leave-one-out-from: fewer than two values of {field} ran on every log")
    vals = [json.loads(k) for k in keys]
    ratio = {(n, i): _ratio_of(runs[(n, k)]) for n in names for i, k in enumerate(keys)}
    for row in _held_out(field, vals, names, ratio):
        print(json.dumps(row), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--dataset", default="all", choices=[*DATASETS, "all"])
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], help="FIELD=VALUE config change")
    ap.add_argument("--leave-one-out", default=None, help="FIELD=V1,V2,... (see the doc)")
    ap.add_argument(
        "--leave-one-out-from",
        nargs="+",
        default=None,
        metavar=("FIELD", "FILE"),
        help="FIELD FILE...: the leave-one-out summary from saved lines of runs per value",
    )
    ap.add_argument("--bags", action="store_true", help="also time the ROS bags")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(run_one(a.dataset, a.max_scans, _changes(a.set))), flush=True)
        return
    if a.leave_one_out_from:
        field, *files = a.leave_one_out_from
        leave_one_out_from(field, files)
        return
    names = list(DATASETS) if a.dataset == "all" else [a.dataset]
    if a.leave_one_out:
        leave_one_out(names, a.leave_one_out, a.max_scans, a.set)
        return
    rows = []
    for name in names:
        r = _child(name, a.max_scans, a.set)
        rows.append(r)
        print(json.dumps(r), flush=True)
    if a.bags:
        for name in BAGS:
            if name in names:
                print(json.dumps(bag_one(name)), flush=True)
    _table(rows)


if __name__ == "__main__":
    main()
