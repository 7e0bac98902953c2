"""Live robot link: the Intel ROS 1 bag replayed over Zenoh into ``augmap serve --zenoh --slam``.

Prints one JSON line per figure:

- ``link.replay.relation_error``: the live session's trajectory (every scan, the graph as it
  stands when the replay ends) against the benchmark's relations, as a ratio to offline
  ``augmap slam``-equivalent mapping of the same bag in the same run (peer);
- ``link.latency``: seconds from a scan's arrival in the session to the publication of the
  first ``/map`` that includes it (p50, p99);
- ``link.cpu``: CPU seconds of the session process per wall second during the replay (share of
  one core), with the load average of the machine.

``python bench/link.py [--rate 10] [--scans N]`` (default: the whole bag, 13631 scans).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _relations(traj: list[tuple[str, object]], carmen: Path, rel: Path) -> dict[str, float]:
    """Relation error with bag scan i relabelled by CARMEN scan i's timestamp."""
    from augmap.slam.evaluate import evaluate_relations, read_relations, relation_report
    from augmap.slam.logs import read_carmen

    texts = [s.timestamp_text for s in read_carmen(carmen).scans]
    relabelled = [(texts[i], p) for i, (_, p) in enumerate(traj) if i < len(texts)]
    rep = relation_report(evaluate_relations(relabelled, read_relations(rel)))  # type: ignore[arg-type]
    return {k: rep[k] for k in ("n", "missing", "trans_mean", "rot_mean")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--scans", type=int, default=0, help="first N scans only (0: all)")
    args = ap.parse_args()
    from augmap.datasets import dataset_path

    bag = dataset_path("slam", "bags", "intel.clf2bag.bag")
    carmen = dataset_path("slam", "intel", "intel.clf.bz2")
    rel = dataset_path("slam", "intel", "intel.relations")
    if bag is None or carmen is None or rel is None:
        print(json.dumps({"bench": "link", "skipped": "../shared/datasets/slam is absent"}))
        return
    import psutil

    from augmap.geometry import Pose2
    from augmap.slam.bags import read_bag
    from augmap.slam.run import run_mapper

    # -- offline, same bag --
    scans = read_bag(bag).scans
    if args.scans:
        scans = scans[: args.scans]
    t0 = time.perf_counter()
    mapper, _ = run_mapper(scans)
    off_wall = time.perf_counter() - t0
    offline = _relations(mapper.trajectory(), carmen, rel)
    # -- live --
    tmp = Path(tempfile.mkdtemp(prefix="augmap-link-bench-"))
    ep = f"tcp/127.0.0.1:{_free_port()}"
    stats_file = tmp / "link.json"
    serve = subprocess.Popen(
        [sys.executable, "-m", "augmap.cli", "serve", "--port", str(_free_port()),
         "--log-level", "warning", "--zenoh", "--zenoh-listen", ep, "--slam",
         "--link-stats", str(stats_file)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    proc = psutil.Process(serve.pid)
    time.sleep(5.0)
    replay_cmd = [sys.executable, "-m", "augmap.cli", "replay", str(bag), "--zenoh-connect", ep,
                  "--rate", str(args.rate), "--quiet"]  # fmt: skip
    if args.scans:
        replay_cmd += ["--max-messages", str(3 * args.scans + 1)]
    cpu0 = sum(proc.cpu_times()[:2])
    w0 = time.monotonic()
    rep = subprocess.run(replay_cmd, capture_output=True, text=True, check=True)
    w1 = time.monotonic()
    cpu1 = sum(proc.cpu_times()[:2])
    replay = json.loads(rep.stdout.strip().splitlines()[-1])
    n_scans = replay["per_topic"].get("/scan", 0)
    # wait until every scan is mapped (the session's status topic), then stop it
    from augmap.link import msgs
    from augmap.link.zenoh_link import ZenohLink, ZenohOptions

    status: list[dict[str, int]] = []
    link = ZenohLink(ZenohOptions(connect=(ep,)))
    link.subscribe(
        "/augmap/link_status",
        msgs.STRING,
        lambda t, d: status.append(json.loads(msgs.deserialize(d, msgs.STRING).data)),
        latched=True,
    )
    end = time.monotonic() + 1800
    while time.monotonic() < end and not (status and status[-1].get("scans_mapped", 0) >= n_scans):
        time.sleep(0.5)
    drain = time.monotonic() - w1
    link.close()
    serve.terminate()
    serve.wait(120)
    st = json.loads(stats_file.read_text())
    traj = [(str(t), Pose2(x, y, yaw)) for t, x, y, yaw in st["trajectory"]]
    live = _relations(traj, carmen, rel)
    load = os.getloadavg()
    ratio = live["trans_mean"] / offline["trans_mean"] if offline["trans_mean"] else None
    print(
        json.dumps(
            {
                "bench": "link.replay.relation_error",
                "value": round(live["trans_mean"], 5),
                "unit": "m",
                "peer": "offline_same_bag",
                "peer_value": round(offline["trans_mean"], 5),
                "ratio": round(ratio, 3) if ratio else None,
                "rot_mean": live["rot_mean"],
                "peer_rot_mean": offline["rot_mean"],
                "relations": live["n"],
                "scans_replayed": n_scans,
                "scans_mapped": st["slam"]["processed"],
                "ingest": {k: v for k, v in st["ingest"].items() if k != "errors"},
                "rate": args.rate,
                "offline_wall_s": round(off_wall, 1),
            }
        )
    )
    lat = st["slam"]["latency_s"]
    print(
        json.dumps(
            {
                "bench": "link.latency",
                "p50": lat["p50"],
                "p99": lat["p99"],
                "max": lat["max"],
                "unit": "s",
                "map_period": 1.0,
                "backlog_max": st["slam"]["backlog_max"],
                "drain_after_replay_s": round(drain, 1),
                "load_avg": [round(v, 1) for v in load],
            }
        )
    )
    print(
        json.dumps(
            {
                "bench": "link.cpu",
                "value": round((cpu1 - cpu0) / (w1 - w0), 3),
                "unit": "core share during the replay",
                "replay_wall_s": round(w1 - w0, 1),
                "rate": args.rate,
                "load_avg": [round(v, 1) for v in load],
            }
        )
    )


if __name__ == "__main__":
    main()
