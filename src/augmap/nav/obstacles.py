"""An obstacle layer fed by 3D points (depth cameras, the headset), with a lifetime per mark.

nav2's obstacle layer takes only what a 2D LiDAR sees in its scan plane; an obstacle below the
plane (an empty pallet, a low box) or above it but under the robot's top (a shelf board, a
hanging duct), and a hole in the floor, stay invisible to it. :class:`TimedObstacleLayer` is the
depth-camera counterpart (like spatio-temporal voxel layers): every 3D point between
``z_min`` and the robot's height marks its cell as an obstacle, every point below ``-drop``
(the floor is missing: a pit, a dock edge) marks a negative obstacle, and each mark lives
``lifetime`` seconds after it was last seen. A cell where the floor itself is seen (|z| below
the floor band) and nothing was marked in the same frame is cleared, so a pallet taken away
stops blocking as soon as the camera looks at its place again.

A cell needs ``min_points`` points of one frame to be marked (a single noisy depth pixel does
not block a corridor). Only points within ``max_range`` of the sensor count: the depth noise of
a stereo or structured-light camera grows with the square of the range, and so does the height
error of a floor point; at the default 4 m and a D455-like sigma of 0.001 + 0.0025 z^2 a floor
point's height error stays under 0.05 / 4 of ``z_min``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from augmap.errors import InputError
from augmap.grid.spec import GridSpec

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class TimedObstacleParams:
    """What marks a cell and for how long.

    Attributes:
        z_min: points above this height (m) are obstacles (the floor's noise stays below).
        z_max: points above this height are ignored (the robot passes under them).
        drop: points lower than ``-drop`` are a hole in the floor (negative obstacle).
        floor_band: points with ``|z| <= floor_band`` are floor: they clear their cell.
        lifetime: seconds a mark lives after its last sighting.
        min_points: points of one frame a cell needs to be marked.
        max_range: points farther than this from the sensor are ignored (m).
    """

    z_min: float = 0.06
    z_max: float = 1.3
    drop: float = 0.08
    floor_band: float = 0.03
    lifetime: float = 20.0
    min_points: int = 2
    max_range: float = 4.0

    def __post_init__(self) -> None:
        if not 0 < self.z_min < self.z_max:
            raise InputError(f"need 0 < z_min < z_max, got {self.z_min}, {self.z_max}")
        if self.drop <= 0 or self.floor_band < 0 or self.floor_band >= self.z_min:
            raise InputError(
                f"need drop > 0 and 0 <= floor_band < z_min, got {self.drop}, {self.floor_band}"
            )
        if self.lifetime <= 0 or self.min_points < 1 or self.max_range <= 0:
            raise InputError("lifetime and max_range must be > 0, min_points >= 1")


class TimedObstacleLayer:
    """Cells marked by 3D points until an expiry time (s, the caller's clock)."""

    def __init__(self, spec: GridSpec, params: TimedObstacleParams | None = None) -> None:
        self.spec = spec
        self.params = params or TimedObstacleParams()
        self.expiry = np.full(spec.shape, -np.inf, dtype=np.float64)
        self.negative = np.zeros(spec.shape, dtype=bool)

    def add_points(
        self, now: float, points: npt.ArrayLike, sensor_xy: npt.ArrayLike | None = None
    ) -> int:
        """Insert a frame's points (N, 3) in the map frame (z above the floor); returns the
        number of cells marked."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        prm = self.params
        if sensor_xy is not None and len(p):
            s = np.asarray(sensor_xy, dtype=np.float64).reshape(2)
            p = p[np.hypot(p[:, 0] - s[0], p[:, 1] - s[1]) <= prm.max_range]
        if len(p) == 0:
            return 0
        z = p[:, 2]
        obstacle = ((z >= prm.z_min) & (z <= prm.z_max)) | (z < -prm.drop)
        floor = np.abs(z) <= prm.floor_band
        cells = self.spec.world_to_cell(p[:, :2])
        inside = self.spec.contains(cells)
        flat = cells[:, 1] * self.spec.width + cells[:, 0]
        ob_cells, ob_n = np.unique(flat[inside & obstacle], return_counts=True)
        marked = ob_cells[ob_n >= prm.min_points]
        floor_cells = np.setdiff1d(np.unique(flat[inside & floor]), marked, assume_unique=True)
        neg_cells, neg_n = np.unique(flat[inside & (z < -prm.drop)], return_counts=True)
        exp = self.expiry.reshape(-1)
        exp[floor_cells] = -np.inf
        exp[marked] = now + prm.lifetime
        negf = self.negative.reshape(-1)
        negf[neg_cells[neg_n >= prm.min_points]] = True
        negf[floor_cells] = False
        return len(marked)

    def mask(self, now: float) -> BoolArray:
        """Cells blocked at ``now``."""
        return np.asarray(self.expiry > now)

    def clear(self) -> None:
        """Forget every mark."""
        self.expiry.fill(-np.inf)
        self.negative.fill(False)
