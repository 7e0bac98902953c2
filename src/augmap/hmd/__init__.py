"""The AR headset as a mapping sensor: meshes, alignment to the robot map, the virtual 3D LiDAR.

- :mod:`augmap.hmd.mesh`: load OBJ/PLY/GLB/STL into z-up REP 103 frames; ray engines
  (``make_engine(mesh, "auto" | "embree" | "open3d" | "numpy")``).
- :mod:`augmap.hmd.alignment`: map <- headset from a marker on the robot; tracking states.
- :mod:`augmap.hmd.sensor`: :class:`VirtualLidar` (Algorithm 1 of the collaborative SLAM paper),
  :func:`full_projection`, and :class:`HmdMapper` (sweeps kept per alignment epoch).
- :mod:`augmap.hmd.poses`, :mod:`augmap.hmd.project`: head-pose files and the library of
  ``augmap hmd project``.
"""

from __future__ import annotations

import importlib
from typing import Any

# Names resolve on first use, so ``augmap --help`` (which imports augmap.hmd.cli) does not pull
# trimesh and numba in.
_WHERE = {
    "Alignment": "alignment",
    "AlignmentState": "alignment",
    "HmdAlignment": "alignment",
    "marker_alignment": "alignment",
    "LoadReport": "mesh",
    "RayEngine": "mesh",
    "RayHits": "mesh",
    "available_backends": "mesh",
    "estimate_floor_z": "mesh",
    "load_mesh": "mesh",
    "load_mesh_with_report": "mesh",
    "make_engine": "mesh",
    "up_transform": "mesh",
    "HmdMapper": "sensor",
    "HmdObservation": "sensor",
    "HmdSensorConfig": "sensor",
    "VirtualLidar": "sensor",
    "full_projection": "sensor",
    "optical_to_head": "sensor",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"augmap.hmd.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'augmap.hmd' has no attribute {name!r}")


__all__ = [
    "Alignment",
    "AlignmentState",
    "HmdAlignment",
    "HmdMapper",
    "HmdObservation",
    "HmdSensorConfig",
    "LoadReport",
    "RayEngine",
    "RayHits",
    "VirtualLidar",
    "available_backends",
    "estimate_floor_z",
    "full_projection",
    "load_mesh",
    "load_mesh_with_report",
    "make_engine",
    "marker_alignment",
    "optical_to_head",
    "up_transform",
]
