"""nav2 costmap cell values (``nav2_costmap_2d/cost_values.hpp``), uint8, one name each.

====  ================================  =====================================================
0     ``FREE_SPACE``                    nothing near
1-252 graded (up to ``MAX_NON_OBSTACLE``) inflation around obstacles, decaying with distance
253   ``INSCRIBED_INFLATED_OBSTACLE``   the robot's centre here puts its body on an obstacle
254   ``LETHAL_OBSTACLE``               an obstacle (or a keep-out cell)
255   ``NO_INFORMATION``                unknown space
====  ================================  =====================================================

The costmap (:mod:`augmap.merge.costmap`) writes these values and the planner
(:mod:`augmap.nav.astar`) reads them; both import them from here.
"""

from __future__ import annotations

from typing import Final

__all__ = [
    "FREE_SPACE",
    "INSCRIBED_INFLATED_OBSTACLE",
    "LETHAL_OBSTACLE",
    "MAX_NON_OBSTACLE",
    "NO_INFORMATION",
]

FREE_SPACE: Final = 0
MAX_NON_OBSTACLE: Final = 252
INSCRIBED_INFLATED_OBSTACLE: Final = 253
LETHAL_OBSTACLE: Final = 254
NO_INFORMATION: Final = 255
