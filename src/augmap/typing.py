"""Array type aliases shared by the whole package.

One name per element type, so a signature reads the same in every module::

    from augmap.typing import FloatArray, I8Array

The aliases say only the element type; the shape is given in each function's docstring
(``(H, W)`` for grids, ``(N, 2)`` for points, and so on). ``I8Array`` is the ROS
``nav_msgs/OccupancyGrid`` cell type (-1 unknown, 0..100 occupied probability) and
``U8Array`` the nav2 costmap cell type (0..255).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["BoolArray", "F32Array", "FloatArray", "I8Array", "I32Array", "IntArray", "U8Array"]

FloatArray = npt.NDArray[np.float64]
"""float64 array: metric coordinates, poses, probabilities."""
F32Array = npt.NDArray[np.float32]
"""float32 array: log-odds grids, scan ranges, images."""
IntArray = npt.NDArray[np.int64]
"""int64 array: cell indices, labels."""
I32Array = npt.NDArray[np.int32]
"""int32 array: compact cell indices in kernels."""
I8Array = npt.NDArray[np.int8]
"""int8 array: occupancy grids (-1 unknown, 0..100)."""
U8Array = npt.NDArray[np.uint8]
"""uint8 array: costmaps (0..255) and 8-bit images."""
BoolArray = npt.NDArray[np.bool_]
"""bool array: masks."""
