"""Layers -> the augmented map (with provenance) -> the nav2 costmap and keep-out mask."""

from augmap.merge.costmap import (
    CostmapParams,
    build_costmap,
    costmap_to_occupancy_grid,
    costmap_window,
    merge_costmap,
    write_keepout_mask,
)
from augmap.merge.costvalues import (
    FREE_SPACE,
    INSCRIBED_INFLATED_OBSTACLE,
    LETHAL_OBSTACLE,
    MAX_NON_OBSTACLE,
    NO_INFORMATION,
)
from augmap.merge.policy import (
    Layers,
    MergeThresholds,
    Policy,
    Source,
    merge_into,
    merge_layers,
)

__all__ = [
    "FREE_SPACE",
    "INSCRIBED_INFLATED_OBSTACLE",
    "LETHAL_OBSTACLE",
    "MAX_NON_OBSTACLE",
    "NO_INFORMATION",
    "CostmapParams",
    "Layers",
    "MergeThresholds",
    "Policy",
    "Source",
    "build_costmap",
    "costmap_to_occupancy_grid",
    "costmap_window",
    "merge_costmap",
    "merge_into",
    "merge_layers",
    "write_keepout_mask",
]
