"""augmap: collaborative, human-augmented, semantic 2D mapping for mobile robots.

The public API is re-exported here. The core (geometry, grids, map files) is imported at once;
the agents' main types (``augmap.Session``, ``augmap.Mapper``, ``augmap.VirtualLidar``, ...) are
imported on first use, since their packages pull heavy dependencies (numba kernels, GTSAM,
Embree, onnxruntime) that ``import augmap`` and the CLI's start-up should not pay for.
"""

from __future__ import annotations

import importlib
from typing import Any

from augmap.errors import AugmapError, InputError, NotAvailableError, StateError
from augmap.geometry import Pose2, wrap_angle
from augmap.grid.mapio import MapFile, read_map, write_map
from augmap.grid.occupancy import LogOddsParams, OccupancyLayer
from augmap.grid.spec import GridSpec, Window

__version__ = "0.1.0"

# name -> module of the agents' public types, imported on first attribute access
_LAZY: dict[str, str] = {
    "Session": "augmap.session",
    "ChangeEvent": "augmap.session",
    "ObjectFootprint": "augmap.merge.objects",
    "ObjectAction": "augmap.merge.objects",
    "Mapper": "augmap.slam.mapper",
    "SlamConfig": "augmap.slam.mapper",
    "ScanRecord": "augmap.slam.logs",
    "read_carmen": "augmap.slam.logs",
    "load_mesh": "augmap.hmd.mesh",
    "make_engine": "augmap.hmd.mesh",
    "HmdAlignment": "augmap.hmd.alignment",
    "HmdSensorConfig": "augmap.hmd.sensor",
    "VirtualLidar": "augmap.hmd.sensor",
    "full_projection": "augmap.hmd.sensor",
    "parse_edits": "augmap.edits.ops",
    "EditLog": "augmap.edits.log",
    "Policy": "augmap.merge.policy",
    "Layers": "augmap.merge.policy",
    "merge_layers": "augmap.merge.policy",
    "CostmapParams": "augmap.merge.costmap",
    "build_costmap": "augmap.merge.costmap",
    "Intrinsics": "augmap.semantic.camera",
    "GroundTruthDetector": "augmap.semantic.detectors",
    "OnnxSegmentationDetector": "augmap.semantic.detectors",
    "SemanticFusion": "augmap.semantic.fusion",
    "AStarConfig": "augmap.nav.astar",
    "AStarPlanner": "augmap.nav.astar",
    "NoPathError": "augmap.nav.astar",
    "plan": "augmap.nav.astar",
    "FuzzyController": "augmap.nav.fuzzy",
    "PeopleTracker": "augmap.nav.tracking",
    "Replanner": "augmap.nav.replan",
    "World": "augmap.sim.world",
    "load_world": "augmap.sim.world",
    "DemoConfig": "augmap.sim.demo",
    "run_demo": "augmap.sim.demo",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'augmap' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "AugmapError",
    "GridSpec",
    "InputError",
    "LogOddsParams",
    "MapFile",
    "NotAvailableError",
    "OccupancyLayer",
    "Pose2",
    "StateError",
    "Window",
    "__version__",
    "read_map",
    "wrap_angle",
    "write_map",
]
__all__ += sorted(_LAZY)  # noqa: PLE0605 - the lazily imported agents' names
