"""The AR headset as a mapping sensor: meshes, alignment to the robot map, the virtual 3D LiDAR.

- :mod:`augmap.hmd.mesh`: load OBJ/PLY/GLB/STL into z-up REP 103 frames; ray engines
  (``make_engine(mesh, "auto" | "embree" | "open3d" | "numpy")``).
- :mod:`augmap.hmd.alignment`: map <- headset from a marker on the robot; tracking states.
- :mod:`augmap.hmd.sensor`: :class:`VirtualLidar` (Algorithm 1 of the collaborative SLAM paper),
  :func:`full_projection`, and :class:`HmdMapper` (sweeps kept per alignment epoch).
- :mod:`augmap.hmd.poses`, :mod:`augmap.hmd.project`: head-pose files and the library of
  ``augmap hmd project``.
"""

from augmap.hmd.alignment import Alignment, AlignmentState, HmdAlignment, marker_alignment
from augmap.hmd.mesh import (
    LoadReport,
    RayEngine,
    RayHits,
    available_backends,
    estimate_floor_z,
    load_mesh,
    load_mesh_with_report,
    make_engine,
    up_transform,
)
from augmap.hmd.sensor import (
    HmdMapper,
    HmdObservation,
    HmdSensorConfig,
    VirtualLidar,
    full_projection,
    optical_to_head,
)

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
