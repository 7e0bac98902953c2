"""GridSpec: the geometry of a 2D grid, exactly as nav2/map_server describe a map.

Arrays on a spec are indexed ``[iy, ix]`` with row 0 at the origin (lowest y), as
``nav_msgs/OccupancyGrid.data``. ``origin`` is the pose (x, y, yaw) of the outer corner of cell
(0, 0) in the map frame; cell (ix, iy) covers grid-frame [ix, ix + 1) x [iy, iy + 1) times the
resolution, and its centre is at +0.5 cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from augmap import limits
from augmap.errors import InputError
from augmap.typing import FloatArray, IntArray

_T = TypeVar("_T", bound=np.generic)

BBox = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax in metres (map frame)


@dataclass(frozen=True, slots=True)
class Window:
    """A rectangle of cells [ix0, ix1) x [iy0, iy1) (half-open), inside a spec."""

    ix0: int
    iy0: int
    ix1: int
    iy1: int

    @property
    def slices(self) -> tuple[slice, slice]:
        """Index an ``[iy, ix]`` array: ``layer[w.slices]``."""
        return slice(self.iy0, self.iy1), slice(self.ix0, self.ix1)

    @property
    def width(self) -> int:
        """Number of columns (cells along x)."""
        return self.ix1 - self.ix0

    @property
    def height(self) -> int:
        """Number of rows (cells along y)."""
        return self.iy1 - self.iy0

    @property
    def empty(self) -> bool:
        """True when the window holds no cell."""
        return self.ix1 <= self.ix0 or self.iy1 <= self.iy0

    def union(self, other: Window | None) -> Window:
        """The smallest window holding both (an empty or missing one adds nothing)."""
        if other is None or other.empty:
            return self
        if self.empty:
            return other
        return Window(
            min(self.ix0, other.ix0),
            min(self.iy0, other.iy0),
            max(self.ix1, other.ix1),
            max(self.iy1, other.iy1),
        )

    def intersect(self, other: Window) -> Window:
        """The cells in both windows; ``Window(0, 0, 0, 0)`` when they do not overlap."""
        w = Window(
            max(self.ix0, other.ix0),
            max(self.iy0, other.iy0),
            min(self.ix1, other.ix1),
            min(self.iy1, other.iy1),
        )
        return _EMPTY if w.empty else w

    def overlaps(self, other: Window) -> bool:
        """Whether the windows share at least one cell (an empty window overlaps nothing)."""
        return not self.intersect(other).empty

    def grow(self, cells: int, within: Window | None = None) -> Window:
        """The window grown by ``cells`` on every side, clipped to ``within`` when given.

        ``within`` is usually ``spec.full_window()``: a dirty window grown by an inflation
        radius stays inside the grid.
        """
        w = Window(self.ix0 - cells, self.iy0 - cells, self.ix1 + cells, self.iy1 + cells)
        return w if within is None else w.intersect(within)

    def as_list(self) -> list[int]:
        """``[ix0, iy0, ix1, iy1]`` (JSON form)."""
        return [self.ix0, self.iy0, self.ix1, self.iy1]


_EMPTY = Window(0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class GridSpec:
    """Size, resolution and placement of a grid.

    Attributes:
        resolution: metres per cell (> 0).
        width: number of cells along the grid's x axis.
        height: number of cells along the grid's y axis.
        origin: (x, y, yaw) of cell (0, 0)'s outer corner in the map frame (m, m, rad).
        frame_id: the frame the origin is expressed in.
    """

    resolution: float
    width: int
    height: int
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_id: str = "map"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise InputError(f"resolution must be a positive number, got {self.resolution!r}")
        if int(self.width) != self.width or int(self.height) != self.height:
            raise InputError(
                f"a grid's width and height are whole numbers of cells, got {self.width!r} x "
                f"{self.height!r}"
            )
        if self.width < 0 or self.height < 0:
            raise InputError(
                f"a grid's width and height cannot be negative, got {self.width} x {self.height}"
            )
        if len(self.origin) != 3 or not all(math.isfinite(float(v)) for v in self.origin):
            raise InputError(f"origin must be 3 finite numbers [x, y, yaw], got {self.origin!r}")
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "origin", tuple(float(v) for v in self.origin))

    # -- construction ---------------------------------------------------------------------------
    @staticmethod
    def covering(
        bbox: BBox, resolution: float, margin: float = 0.0, frame_id: str = "map"
    ) -> GridSpec:
        """An axis-aligned spec whose cells cover ``bbox`` (+ margin), origin on the bbox corner."""
        xmin, ymin, xmax, ymax = bbox
        xmin -= margin
        ymin -= margin
        xmax += margin
        ymax += margin
        if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax)):
            raise InputError(f"cannot cover a box with non-finite corners {bbox!r}")
        if not (math.isfinite(resolution) and resolution > 0):
            raise InputError(f"resolution must be a positive number, got {resolution!r}")
        fw = (xmax - xmin) / resolution - 1e-9
        fh = (ymax - ymin) / resolution - 1e-9
        what = (
            f"a grid covering [{xmin:.6g}, {xmax:.6g}] x [{ymin:.6g}, {ymax:.6g}] m at "
            f"{resolution:g} m"
        )
        limits.check_grid(what, max(1.0, math.ceil(fw)), max(1.0, math.ceil(fh)))
        w = max(1, math.ceil(fw))
        h = max(1, math.ceil(fh))
        return GridSpec(resolution, w, h, (xmin, ymin, 0.0), frame_id)

    @property
    def shape(self) -> tuple[int, int]:
        """Numpy shape of a layer on this spec: (height, width)."""
        return (self.height, self.width)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the grid in metres."""
        return (self.width * self.resolution, self.height * self.resolution)

    def _rot(self) -> tuple[float, float]:
        yaw = self.origin[2]
        return math.cos(yaw), math.sin(yaw)

    # -- coordinates ----------------------------------------------------------------------------
    def world_to_grid(self, xy: npt.ArrayLike) -> FloatArray:
        """Map-frame metres (N, 2) -> continuous cell coordinates (N, 2); cell i covers [i, i+1)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c, s = self._rot()
        dx = p[:, 0] - self.origin[0]
        dy = p[:, 1] - self.origin[1]
        out = np.empty_like(p)
        out[:, 0] = (c * dx + s * dy) / self.resolution
        out[:, 1] = (-s * dx + c * dy) / self.resolution
        return out

    def grid_to_world(self, g: npt.ArrayLike) -> FloatArray:
        """Continuous cell coordinates (N, 2) -> map-frame metres (N, 2)."""
        p = np.asarray(g, dtype=np.float64).reshape(-1, 2) * self.resolution
        c, s = self._rot()
        out = np.empty_like(p)
        out[:, 0] = c * p[:, 0] - s * p[:, 1] + self.origin[0]
        out[:, 1] = s * p[:, 0] + c * p[:, 1] + self.origin[1]
        return out

    def world_to_cell(self, xy: npt.ArrayLike) -> IntArray:
        """Map-frame metres (N, 2) -> integer cells (N, 2) as (ix, iy); may lie outside the grid."""
        return np.floor(self.world_to_grid(xy)).astype(np.int64)

    def cell_to_world(self, cells: npt.ArrayLike) -> FloatArray:
        """Integer cells (N, 2) as (ix, iy) -> map-frame metres of the cell centres (N, 2)."""
        return self.grid_to_world(np.asarray(cells, dtype=np.float64).reshape(-1, 2) + 0.5)

    def contains(self, cells: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Which of the (N, 2) integer cells (ix, iy) lie inside the grid."""
        c = np.asarray(cells).reshape(-1, 2)
        return (c[:, 0] >= 0) & (c[:, 0] < self.width) & (c[:, 1] >= 0) & (c[:, 1] < self.height)

    def contains_world(self, xy: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Which map-frame points (N, 2) lie on the grid."""
        return self.contains(self.world_to_cell(xy))

    def bbox(self) -> BBox:
        """Map-frame axis-aligned bounding box of the whole grid (m)."""
        corners = self.grid_to_world(
            [[0, 0], [self.width, 0], [0, self.height], [self.width, self.height]]
        )
        return (
            float(corners[:, 0].min()),
            float(corners[:, 1].min()),
            float(corners[:, 0].max()),
            float(corners[:, 1].max()),
        )

    def _grid_bbox(self, bbox: BBox) -> tuple[float, float, float, float]:
        xmin, ymin, xmax, ymax = bbox
        g = self.world_to_grid([[xmin, ymin], [xmax, ymin], [xmin, ymax], [xmax, ymax]])
        return (
            float(g[:, 0].min()),
            float(g[:, 1].min()),
            float(g[:, 0].max()),
            float(g[:, 1].max()),
        )

    def window(self, bbox: BBox) -> Window:
        """The cells touched by a map-frame bbox, clipped to the grid (possibly empty)."""
        gx0, gy0, gx1, gy1 = self._grid_bbox(bbox)
        ix0 = max(0, math.floor(gx0))
        iy0 = max(0, math.floor(gy0))
        ix1 = min(self.width, math.floor(gx1) + 1)
        iy1 = min(self.height, math.floor(gy1) + 1)
        return Window(ix0, iy0, max(ix0, ix1), max(iy0, iy1))

    def full_window(self) -> Window:
        """The window of every cell."""
        return Window(0, 0, self.width, self.height)

    def grow(self, bbox: BBox) -> tuple[GridSpec, tuple[int, int]]:
        """The smallest spec (same resolution, yaw and cell lattice) containing self and bbox.

        Returns:
            (new_spec, (dx, dy)): old cell (ix, iy) is new cell (ix + dx, iy + dy).
        """
        gx0, gy0, gx1, gy1 = self._grid_bbox(bbox)
        if not all(math.isfinite(v) for v in (gx0, gy0, gx1, gy1)):
            raise InputError(f"cannot grow a grid to a box with non-finite corners {bbox!r}")
        limits.check_grid(
            f"growing the {self.width} x {self.height} grid to cover {bbox!r}",
            max(gx1, self.width) - min(gx0, 0) + 1,
            max(gy1, self.height) - min(gy0, 0) + 1,
        )
        eps = 1e-6  # a bbox edge exactly on a cell edge must stay inside after rounding
        lo_x = min(0, math.floor(gx0 - eps))
        lo_y = min(0, math.floor(gy0 - eps))
        hi_x = max(self.width, math.floor(gx1 + eps) + 1)
        hi_y = max(self.height, math.floor(gy1 + eps) + 1)
        dx, dy = -lo_x, -lo_y
        new_origin = self.grid_to_world([[lo_x, lo_y]])[0]
        spec = GridSpec(
            self.resolution,
            hi_x - lo_x,
            hi_y - lo_y,
            (float(new_origin[0]), float(new_origin[1]), self.origin[2]),
            self.frame_id,
        )
        return spec, (dx, dy)

    def to_dict(self) -> dict[str, object]:
        """The spec as a JSON object (resolution, width, height, origin, frame_id)."""
        return {
            "resolution": self.resolution,
            "width": self.width,
            "height": self.height,
            "origin": list(self.origin),
            "frame_id": self.frame_id,
        }

    @staticmethod
    def from_dict(d: dict[str, object]) -> GridSpec:
        """A spec from :meth:`to_dict`'s form (origin defaults to 0, frame_id to ``map``)."""
        origin = d.get("origin", (0.0, 0.0, 0.0))
        return GridSpec(
            float(d["resolution"]),  # type: ignore[arg-type]
            int(d["width"]),  # type: ignore[call-overload]
            int(d["height"]),  # type: ignore[call-overload]
            tuple(float(v) for v in origin),  # type: ignore[arg-type,attr-defined]
            str(d.get("frame_id", "map")),
        )


def embed(
    src: npt.NDArray[_T], offset: tuple[int, int], shape: tuple[int, int], fill: float
) -> npt.NDArray[_T]:
    """``src`` placed at cell offset (dx, dy) in a new ``[iy, ix]`` array of ``shape``.

    Old cell (ix, iy) lands on new cell (ix + dx, iy + dy) (:meth:`GridSpec.grow`'s offset);
    parts outside ``shape`` are cropped and new cells not covered by ``src`` get ``fill``.
    """
    out = np.full(shape, fill, dtype=src.dtype)
    dx, dy = offset
    h, w = src.shape
    x0, y0 = max(0, dx), max(0, dy)
    x1, y1 = min(shape[1], dx + w), min(shape[0], dy + h)
    if x1 > x0 and y1 > y0:
        out[y0:y1, x0:x1] = src[y0 - dy : y1 - dy, x0 - dx : x1 - dx]
    return out
