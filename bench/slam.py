"""SLAM benchmark on the Freiburg/Radish logs: relation error, speed and memory vs published peers.

Usage: ``.venv/bin/python bench/slam.py [--dataset intel|aces|fr-clinic|all] [--max-scans N]``

Prints one JSON line per log: ``value`` is the mean translational relation error (m) and
``ratio`` = value / peer, the peer being graph mapping's published figure (the issue's target);
the line also carries rotation error, wall time, real-time factor (log duration / wall time),
peak resident memory, the loop-closure count, and every published figure with its ratio. Each log
runs in its own process so peak memory is per log. Numba kernels come from the on-disk cache (a
warm start); the first run after a code change also compiles them.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

DATASETS = {
    "intel": ("slam/intel/intel.clf.bz2", "slam/intel/intel.relations"),
    "aces": ("slam/aces/aces.clf.bz2", "slam/aces/aces.relations"),
    "fr-clinic": (
        "slam/fr-clinic/fr-clinic_robotlaser.clf.bz2",
        "slam/fr-clinic/fr-clinic.relations",
    ),
}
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
}
CARTO_RTF = {"intel": 15.0, "aces": 33.0, "fr-clinic": 482.0}


def run_one(name: str, max_scans: int | None) -> dict[str, object]:
    from augmap.datasets import dataset_path
    from augmap.slam.evaluate import evaluate_relations, read_relations
    from augmap.slam.logs import read_carmen
    from augmap.slam.run import run_mapper

    log_rel, rel_rel = DATASETS[name]
    lp, rp = dataset_path(*log_rel.split("/")), dataset_path(*rel_rel.split("/"))
    if lp is None or rp is None:
        return {"bench": f"slam.{name}", "skipped": "dataset absent (../shared/datasets)"}
    t0 = time.perf_counter()
    log = read_carmen(lp)
    read_s = time.perf_counter() - t0
    rel = read_relations(rp)
    scans = log.scans[:max_scans] if max_scans else log.scans
    mapper, stats = run_mapper(scans)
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
    return {
        "bench": f"slam.{name}.trans_mean",
        "value": round(tm, 5),
        "unit": "m",
        "peer": "graph_mapping",
        "ratio": round(tm / PEERS[name]["graph_mapping"][0], 3),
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
        "wall_s": stats["wall_s"],
        "read_s": round(read_s, 2),
        "realtime_factor": rtf,
        "realtime_factor_peer": {
            "cartographer_6core": CARTO_RTF[name],
            "ratio": round(float(rtf or 0) / CARTO_RTF[name], 3),
        },
        "peak_rss_mb": round(peak_mb, 1),
        "timing_s": stats["timing_s"],
        "peers": peers,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="all", choices=[*DATASETS, "all"])
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(run_one(a.dataset, a.max_scans)), flush=True)
        return
    names = list(DATASETS) if a.dataset == "all" else [a.dataset]
    for name in names:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--dataset", name, "--child"]
        if a.max_scans:
            cmd += ["--max-scans", str(a.max_scans)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(json.dumps({"bench": f"slam.{name}", "error": out.stderr.strip()[-500:]}))
            continue
        print(out.stdout.strip().splitlines()[-1], flush=True)


if __name__ == "__main__":
    main()
