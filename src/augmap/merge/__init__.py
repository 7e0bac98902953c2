"""Layers -> the augmented map (with provenance) -> the nav2 costmap and keep-out mask."""

from augmap.merge.costmap import (
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    NO_INFORMATION,
    build_costmap,
    costmap_to_occupancy_grid,
    write_keepout_mask,
)

__all__ = [
    "INSCRIBED_INFLATED_OBSTACLE",
    "LETHAL_OBSTACLE",
    "NO_INFORMATION",
    "build_costmap",
    "costmap_to_occupancy_grid",
    "write_keepout_mask",
]
