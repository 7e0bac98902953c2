"""The shipped Foxglove layout names only topics, fields and services augmap publishes."""

from __future__ import annotations

import json
from pathlib import Path

from foxglove import Context

from augmap.merge.policy import Source
from augmap.viewer.channels import Channels
from augmap.viewer.messages import GRID_FIELD_NAMES

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"
PUBLISHED_BACK = {"/augmap/edit/keepout", "/augmap/edit/occupy", "/goal_pose", "/initialpose"}


def _leaves(node: object) -> set[str]:
    if isinstance(node, str):
        return {node}
    assert isinstance(node, dict)
    return _leaves(node["first"]) | _leaves(node["second"])


def test_layout_refers_to_real_topics_and_fields() -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    panels = layout["configById"]
    assert _leaves(layout["layout"]) == set(panels)
    ch = Channels(Context())
    topics = {c.topic() for c in vars(ch).values() if hasattr(c, "topic")}
    for pid, cfg in panels.items():
        if pid.startswith("3D!"):
            assert set(cfg["topics"]) <= topics, pid
            grid = cfg["topics"]["/augmap/map"]
            assert grid["colorField"] in GRID_FIELD_NAMES
            if grid["colorField"] == "source":
                assert grid["maxValue"] == max(Source)
            pub = cfg["publish"]
            assert {v for k, v in pub.items() if k.endswith("Topic")} <= PUBLISHED_BACK
        elif pid.startswith("Plot!"):
            assert all(p["value"].split(".")[0] in topics for p in cfg["paths"])
        elif pid.startswith("RosOut!"):
            assert cfg["topicToRender"] in topics
        elif pid.startswith("CallService!"):
            assert cfg["serviceName"] in {"/augmap/undo", "/augmap/redo", "/augmap/plan"}
