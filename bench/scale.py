"""Scale-out on this machine: robot and headset agents as processes on one ``augmap serve``.

``python bench/scale.py [--robots 10] [--headsets 10] [--seconds 60]`` starts ``augmap serve
--zenoh`` and the agents on loopback: each robot agent replays its own stretch of the Intel log
at 1x (placed by a known start pose), each headset agent sweeps the copyroom mesh along its
real camera path at 30 Hz. After ``--seconds`` it prints one JSON line per figure:

- ``scale.latency``: seconds from an agent's layer message (its header stamp) to the session
  holding it (the hub composed it into the robot or HMD layer), p50 / p99 per kind;
- ``scale.cpu``: CPU seconds per wall second (share of one core) of each kind of agent (mean)
  and of the session process;
- ``scale.traffic``: bytes per second the session received from each kind of agent (mean);
- ``scale.projection``: the machines of this kind (``os.cpu_count()`` cores) a site with
  ``--site-robots`` robots and ``--site-headsets`` headsets needs, from the CPU figures: agents
  anywhere (each on its own robot or companion PC) plus the session's share per agent.

The machine is shared: the load average is printed with every line (``uptime``), and speed
figures taken under load overstate the cost.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _status(endpoint: str) -> dict[str, Any]:
    import zenoh

    cfg = {"mode": "peer", "scouting": {"multicast": {"enabled": False}}}
    cfg["connect"] = {"endpoints": [endpoint]}
    with zenoh.open(zenoh.Config.from_json5(json.dumps(cfg))) as s:
        for r in s.get("fleet/session/status", timeout=10.0):
            if r.ok is not None:
                return dict(json.loads(r.ok.payload.to_string()))
    return {"agents": []}


def _cpu(procs: dict[str, Any]) -> dict[str, float]:
    out = {}
    for name, p in procs.items():
        try:
            t = p.cpu_times()
            out[name] = t.user + t.system
        except Exception:
            out[name] = math.nan
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--headsets", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--site-robots", type=int, default=100)
    ap.add_argument("--site-headsets", type=int, default=100)
    args = ap.parse_args()
    import numpy as np
    import psutil

    from augmap.datasets import dataset_path

    log = dataset_path("slam", "intel", "intel.clf.bz2")
    mesh = dataset_path("meshes", "copyroom", "copyroom_c2000_opt.ply")
    poses = dataset_path("meshes", "copyroom", "copyroom_gt_poses.zip")
    if log is None or mesh is None or poses is None:
        print(json.dumps({"bench": "scale", "skipped": "../shared/datasets is absent"}))
        return
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.hmd.test_copyroom import UP, up_to_z

    tmp = Path(tempfile.mkdtemp(prefix="augmap-scale-"))
    up = tmp / "up.txt"
    np.savetxt(up, up_to_z(UP))
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    port = _free_port()
    py = [sys.executable, "-m", "augmap.cli"]
    logs: list[Any] = []

    def start(name: str, cmd: list[str]) -> subprocess.Popen[bytes]:
        f = (tmp / f"{name}.log").open("w")
        logs.append(f)
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=tmp)

    serve = start(
        "serve",
        [
            *py,
            "serve",
            "--port",
            str(port),
            "--zenoh",
            "--zenoh-listen",
            endpoint,
            "--size",
            "10x10",
            "--log-level",
            "warning",
        ],
    )
    time.sleep(8.0)
    agents: dict[str, subprocess.Popen[bytes]] = {}
    span = 13631 // max(1, args.robots)
    for i in range(args.robots):
        agents[f"robot/R{i}"] = start(
            f"R{i}",
            [
                *py,
                "agent",
                "robot",
                "--id",
                f"R{i}",
                "--zenoh-connect",
                endpoint,
                "--bag",
                str(log),
                "--scans",
                f"{i * span}:{(i + 1) * span}",
                "--rate",
                "1",
                "--start-pose",
                f"{3.0 * i},0,0",
                "--hold",
                "-1",
                "--quiet",
            ],
        )
    for j in range(args.headsets):
        agents[f"hmd/H{j}"] = start(
            f"H{j}",
            [
                *py,
                "agent",
                "hmd",
                "--id",
                f"H{j}",
                "--zenoh-connect",
                endpoint,
                "--mesh",
                str(mesh),
                "--poses",
                str(poses),
                "--transform",
                str(up),
                "--pose-frame",
                "optical",
                "--rate",
                "30",
                "--alignment",
                f"{3.0 * j},-3,0",
                "--hold",
                "-1",
                "--quiet",
            ],
        )
    procs = {"serve": psutil.Process(serve.pid)}
    procs.update({k: psutil.Process(p.pid) for k, p in agents.items()})
    # start-up: every agent has loaded its log or mesh, joined, and had a layer composed
    end = time.monotonic() + 300.0
    while time.monotonic() < end:
        st = {f"{a['kind']}/{a['id']}": a for a in _status(endpoint)["agents"]}
        if all(st.get(k, {}).get("composed_version", -1) >= 0 for k in agents):
            break
        time.sleep(2.0)
    c0, t0 = _cpu(procs), time.monotonic()
    s0 = _status(endpoint)
    time.sleep(args.seconds)
    c1, t1 = _cpu(procs), time.monotonic()
    s1 = _status(endpoint)
    for p in [*agents.values(), serve]:
        p.terminate()
    for p in [*agents.values(), serve]:
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
    for f in logs:
        f.close()
    wall = t1 - t0
    load = [round(v, 2) for v in os.getloadavg()]
    cpu = {k: (c1[k] - c0[k]) / wall for k in procs}
    by = {"robot": [], "hmd": []}  # type: dict[str, list[float]]
    for k, v in cpu.items():
        if "/" in k:
            by[k.split("/")[0]].append(v)
    a0 = {f"{a['kind']}/{a['id']}": a for a in s0["agents"]}
    a1 = {f"{a['kind']}/{a['id']}": a for a in s1["agents"]}
    traffic = {"robot": [], "hmd": []}  # type: dict[str, list[float]]
    for k, a in a1.items():
        b0 = a0.get(k, {}).get("counts", {}).get("bytes", 0)
        traffic[a["kind"]].append((a["counts"].get("bytes", 0) - b0) / wall)
    lat = s1.get("latency", {})
    base = {"robots": args.robots, "headsets": args.headsets, "seconds": round(wall, 1)}
    base["loadavg"] = load
    print(json.dumps({"figure": "scale.latency", **base, **lat}))
    mean = {k: round(float(np.mean(v)), 4) if v else None for k, v in by.items()}
    print(json.dumps({"figure": "scale.cpu", **base, "agent_mean": mean,
                      "serve": round(cpu["serve"], 4)}))  # fmt: skip
    tr = {k: round(float(np.mean(v))) if v else None for k, v in traffic.items()}
    print(json.dumps({"figure": "scale.traffic", **base, "bytes_per_s_mean": tr}))
    n_agents = args.robots + args.headsets
    per_agent_serve = cpu["serve"] / max(1, n_agents)
    cores = os.cpu_count() or 1
    need = (
        args.site_robots * (mean["robot"] or 0.0)
        + args.site_headsets * (mean["hmd"] or 0.0)
        + (args.site_robots + args.site_headsets) * per_agent_serve
    )
    print(
        json.dumps(
            {
                "figure": "scale.projection",
                **base,
                "site": [args.site_robots, args.site_headsets],
                "cores_needed": round(need, 1),
                "machines": math.ceil(need / cores),
                "cores_per_machine": cores,
                "session_cores": round(
                    (args.site_robots + args.site_headsets) * per_agent_serve, 2
                ),
            }
        )
    )


if __name__ == "__main__":
    main()
