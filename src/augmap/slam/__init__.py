"""Robot 2D LiDAR SLAM: log/bag readers, scan matching, submaps, pose graph, mapper, evaluation.

The main entry points (imported lazily, since the back end pulls GTSAM)::

    from augmap.slam import Mapper, SlamConfig, read_carmen, read_bag
    log = read_carmen("intel.clf.bz2")
    mapper = Mapper(SlamConfig())
    for scan in log:
        pose = mapper.add_scan(scan)        # robot pose in the map frame
    mapper.finish()
    spec, data = mapper.occupancy()         # int8 ROS occupancy values on a GridSpec
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ScanRecord": "augmap.slam.logs",
    "read_carmen": "augmap.slam.logs",
    "read_bag": "augmap.slam.bags",
    "SlamConfig": "augmap.slam.config",
    "Mapper": "augmap.slam.mapper",
    "evaluate_relations": "augmap.slam.evaluate",
    "read_relations": "augmap.slam.evaluate",
    "read_tum": "augmap.slam.evaluate",
    "write_tum": "augmap.slam.evaluate",
}

__all__ = [
    "Mapper",
    "ScanRecord",
    "SlamConfig",
    "evaluate_relations",
    "read_bag",
    "read_carmen",
    "read_relations",
    "read_tum",
    "write_tum",
]


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'augmap.slam' has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)
