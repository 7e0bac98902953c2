"""A simulated run recorded at simulated time: session changes, scans, plans, people, events."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from augmap.geometry import Pose2
from augmap.viewer.messages import PersonState
from augmap.viewer.runrec import RunRecording

from .test_record import read_mcap


def test_run_recording_in_simulated_time(session, tmp_path: Path) -> None:
    rec = RunRecording(tmp_path / "run.mcap", session_period=0.5, full_interval=2.0)
    rec.follow(session)
    for k in range(40):  # 4 s at 10 Hz
        t = 0.1 * k
        session.set_robot_pose(Pose2(0.5 + 0.05 * k, 1.5, 0.0))
        rec.scan(t, np.full(181, 3.0), -np.pi / 2, np.pi / 180, 30.0)
        if k == 10:
            session.apply_edits(
                [{"op": "circle", "action": "occupy", "center": [3, 1], "radius": 0.2}]
            )
        if k == 20:
            rec.plan(t, [(0.5, 1.5), (3.0, 1.5), (4.5, 2.5)])
            rec.people(t, [PersonState("p1", 2.0, 2.0, 0.5, 0.0, ((0.04, 0), (0, 0.09)))])
        if k == 30:
            rec.event(t, "collision with person p1", "warning", "patrol")
        rec.step(t)
    path = rec.close()
    topics = read_mcap(path)
    assert len(topics["/scan"]) == 40
    for name, msgs in topics.items():
        times = [t for t, _ in msgs]
        assert times == sorted(times), name
        assert times[-1] <= int(3.9e9) + 1, name
    # the session was flushed on the simulated clock: poses at most every 0.5 s, not per call
    assert 6 <= len(topics["/robot/pose"]) <= 10
    _, scene = topics["/augmap/scene"][-1]
    ids = {e.id for e in scene.entities}
    assert {"plan/robot", "person/p1", "edit/3"} <= ids
    person = next(e for e in scene.entities if e.id == "person/p1")
    assert len(person.lines) >= 2  # the disc and the covariance ellipse
    ((t_log, log),) = topics["/augmap/log"]
    assert log.message == "collision with person p1" and t_log == int(round(3.0e9))
