"""Agents as processes: ``augmap serve --zenoh`` consumes robot and headset agents over real
Zenoh on loopback; an agent killed with SIGKILL is seen through its liveliness token and its
layer stays in the session, marked stale."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tests.hmd.test_copyroom import UP, up_to_z

from .conftest import Agents, ServeProcess, ZenohClient, free_port, layer

SCANS = 300


@pytest.mark.slow
def test_robot_and_headset_agents_then_kill(
    tmp_path: Path, dataset: Callable[..., Path], agents: Agents
) -> None:
    log = dataset("slam", "intel", "intel.clf.bz2")
    mesh = dataset("meshes", "copyroom", "copyroom_c2000_opt.ply")
    poses = dataset("meshes", "copyroom", "copyroom_gt_poses.zip")
    up = tmp_path / "up.txt"
    np.savetxt(up, up_to_z(UP))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    serve = ServeProcess(["--zenoh", "--zenoh-listen", endpoint, "--size", "10x10"], tmp_path)
    z = ZenohClient(endpoint)
    try:
        agents.start(
            "r1", "robot", "--id", "R1", "--zenoh-connect", endpoint, "--bag", str(log),
            "--scans", f"0:{SCANS}", "--rate", "0", "--map-period", "0.3", "--hold", "-1",
        )  # fmt: skip
        agents.start(
            "h1", "hmd", "--id", "H1", "--zenoh-connect", endpoint, "--mesh", str(mesh),
            "--poses", str(poses), "--transform", str(up), "--pose-frame", "optical",
            "--every", "150", "--rate", "0", "--alignment", "0,0,0", "--hold", "-1",
        )  # fmt: skip
        agents.start(
            "h2", "hmd", "--id", "H2", "--zenoh-connect", endpoint, "--mesh", str(mesh),
            "--poses", str(poses), "--transform", str(up), "--pose-frame", "optical",
            "--every", "150", "--rate", "5", "--alignment", "3,-2,90", "--hold", "-1",
        )  # fmt: skip
        assert z.wait(
            lambda s: "robot/R1" in s and "hmd/H1" in s and s["hmd/H1"]["observed_cells"] > 500,
            180,
        ), agents.log("r1") + agents.log("h1")
        # the second headset: its own alignment, its own cells, its own undo history
        # (both headsets composed into the session: ownership is counted on what it holds)
        assert z.wait(lambda s: '"sweeps"' in agents.log("h2") and s["hmd/H2"]["undo_steps"] > 1
                      and all(s[h]["composed_version"] == s[h]["map_version"]
                              for h in ("hmd/H1", "hmd/H2")), 120
                      ), agents.log("h2")  # fmt: skip
        st = z.status()
        h2 = st["hmd/H2"]
        assert h2["placement"] == pytest.approx([3.0, -2.0, np.pi / 2])
        assert h2["owned_cells"] > 20 and st["hmd/H1"]["owned_cells"] > 20
        before = layer(serve.url, "hmd")
        out = z.get("fleet/session/undo/hmd/H2")
        assert out is not None and out["ok"] and out["undone"] == 1, out
        assert z.wait(lambda s: s["hmd/H2"]["undo_steps"] == h2["undo_steps"] - 1, 10)
        end = time.monotonic() + 20
        while np.array_equal(layer(serve.url, "hmd"), before) and time.monotonic() < end:
            time.sleep(0.3)
        assert not np.array_equal(layer(serve.url, "hmd"), before)
        bad = z.get("fleet/session/undo/robot/R1")
        assert bad is not None and not bad["ok"] and "undo history" in bad["error"]

        # the robot's log is mapped to its end: its final map is in the session
        def robot_done(s: dict) -> bool:
            r = s.get("robot/R1")
            return (
                r is not None
                and '"scans": 300' in agents.log("r1")
                and r["composed_version"] == r["map_version"]
            )

        assert z.wait(robot_done, 180), agents.log("r1")
        time.sleep(1.0)  # the last map may still have been on its way: let it be composed
        assert z.wait(robot_done, 60), z.status()
        st = z.status()
        r1, h1 = st["robot/R1"], st["hmd/H1"]
        assert r1["state"] == "live" and r1["placed_by"] == "reference"
        assert h1["state"] == "live" and h1["tracking"] == "tracking"
        assert h1["placed_by"] == "manual" and h1["placement"] == [0.0, 0.0, 0.0]
        robot = layer(serve.url, "robot")
        assert (robot >= 65).sum() > 200 and ((robot >= 0) & (robot <= 25)).sum() > 5000
        assert r1["owned_cells"] == int((robot >= 0).sum())
        hmd = layer(serve.url, "hmd")
        assert (hmd >= 0).sum() > 500

        # kill -9 the robot: its token goes, it is stale, and its map stays as it was
        agents.procs["r1"].send_signal(signal.SIGKILL)
        assert z.wait(lambda s: s["robot/R1"]["state"] == "stale", 30), z.status()
        st = z.status()
        assert st["robot/R1"]["stale_since"] is not None
        assert st["hmd/H1"]["state"] == "live"
        after = layer(serve.url, "robot")
        assert np.array_equal(after, robot)
    finally:
        z.close()
        serve.stop()
