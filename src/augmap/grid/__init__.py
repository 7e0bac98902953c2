"""The shared map representation: grid geometry, occupancy layers, nav2 map files, pictures."""

from augmap.grid.mapio import MapFile, read_map, write_map
from augmap.grid.occupancy import LogOddsParams, OccupancyLayer
from augmap.grid.spec import GridSpec, Window

__all__ = [
    "GridSpec",
    "LogOddsParams",
    "MapFile",
    "OccupancyLayer",
    "Window",
    "read_map",
    "write_map",
]
