"""augmap: collaborative, human-augmented, semantic 2D mapping for mobile robots.

The public core is re-exported here; the agents live in their subpackages (``augmap.slam``,
``augmap.hmd``, ``augmap.edits``, ``augmap.semantic``, ``augmap.merge``, ``augmap.nav``,
``augmap.sim``, ``augmap.server``) and are imported on use, since some pull heavy dependencies.
"""

from augmap.errors import AugmapError, InputError, NotAvailableError, StateError
from augmap.geometry import Pose2, wrap_angle
from augmap.grid.mapio import MapFile, read_map, write_map
from augmap.grid.occupancy import LogOddsParams, OccupancyLayer
from augmap.grid.spec import GridSpec, Window

__version__ = "0.1.0"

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
