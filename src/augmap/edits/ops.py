"""Human edits as frozen values in map-frame metres, their JSON form, and their rasterisation.

(About 800 lines on purpose: every edit kind is a frozen value with its JSON form, its range
checks and its rasteriser side by side, so a new kind is one class in one place.)

An edit is a shape plus an action:

- shapes: ``cells`` (points: the cell under each point), ``stroke`` (a polyline with a width),
  ``line`` (a segment with a thickness: walls where glass is), ``polygon``, ``rectangle`` (two
  opposite corners, axis-aligned in the map frame), ``circle`` (centre + radius);
- actions: ``occupy`` (an obstacle), ``free`` (erase an artefact), ``unknown`` (back to no
  information), ``keepout`` (the robot must not enter; not an obstacle for SLAM and not part of
  the occupancy map: it goes to the costmap and the keep-out filter mask), ``clear`` (forget
  earlier human decisions, occupancy and keep-out alike, so the sensors decide again).

Rasterisation rules (on any :class:`GridSpec`, rotated ones included; the work is limited to the
edit's bounding box, so an edit costs O(its area)):

- area shapes (polygon, rectangle, circle) take the cells whose centre lies inside (even-odd rule
  for polygons; a centre exactly on a left/bottom edge is inside, on a right/top edge outside);
- strokes and lines take the cells whose centre lies within half the width of the centre line,
  and every cell the centre line passes through, so even a zero-width wall is connected;
- cells take the cell containing each point.

Validation happens in two steps, both before any cell is computed:

1. the JSON form (:func:`parse_edits`, no map needed): coordinates are finite numbers (not
   strings or booleans) with ``|x|, |y| <=`` :data:`MAX_COORD_M`; widths and thicknesses in
   ``[0,`` :data:`MAX_SIZE_M` ``]``, radii in ``(0,`` :data:`MAX_SIZE_M` ``]``; at most
   :data:`MAX_POINTS` vertices; polygons need 3 points, lines exactly 2, strokes at least 1;
   unknown fields are rejected; ``-0.0`` reads as ``0.0``; errors name the edit's index and the
   field and quote the value shortly;
2. against the map (:func:`check_bounds`, called by :func:`check_inside`, which the session runs
   when it accepts an edit): the edit's bounding box (vertices, plus half the width or the
   radius) must lie inside the *edit bound* of the grid, the grid's bounding box grown on every
   side by :func:`edit_margin` (its longer side, at least :data:`MIN_MARGIN_M`), so cell
   coordinates stay small whatever the input; and the rasterisation work it would cost (cells
   visited, :func:`raster_work`) must stay under :data:`MAX_RASTER_WORK`.

Edits partly outside a map are clipped to it (only cells inside are written); an edit that covers
no cell of the map is rejected by :func:`check_inside`, and so is a degenerate shape
(:func:`check_shape`: a zero-length line, a zero-area rectangle or polygon). Edits read back from
a session's database are not checked for shape, so a log written before that rule still opens.
Edits stay in metres, so a map that grows or is re-optimised re-rasterises them; an edit
accepted on an earlier, larger map that now reaches beyond the edit bound is kept in the log but
draws nothing on the current grid.

The gaze helper :func:`gaze_cell` intersects the AR wearer's heading ray with the floor plane.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import numpy.typing as npt
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from augmap.errors import InputError
from augmap.grid.raytrace import trace_cells
from augmap.grid.spec import BBox, GridSpec, Window
from augmap.jsonio import MAX_JSON_BYTES, loads_bounded, short_repr
from augmap.typing import BoolArray

Point = tuple[float, float]

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "edits.schema.json"

#: Largest ``|x|`` or ``|y|`` of an edit vertex (m): beyond any map, small enough for any kernel.
MAX_COORD_M = 1.0e7
#: Largest width, thickness or radius (m).
MAX_SIZE_M = 1.0e5
#: Most vertices in one edit.
MAX_POINTS = 100_000
#: Smallest margin (m) of the edit bound around a grid (see :func:`edit_margin`).
MIN_MARGIN_M = 10.0
#: Most cells one edit's rasterisation may visit (about a second of work at the worst).
MAX_RASTER_WORK = 64_000_000


class EditBoundsError(InputError):
    """An edit outside the edit bound of a grid, or too costly to draw on it."""


class Action(StrEnum):
    """What an edit does to the cells it covers."""

    OCCUPY = "occupy"
    FREE = "free"
    UNKNOWN = "unknown"
    KEEPOUT = "keepout"
    CLEAR = "clear"


# ---------------------------------------------------------------------------------------------
# the values
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Edit:
    """Base of the edit values: ``action`` and the author's name; subclasses hold the shape."""

    action: Action

    op = "edit"

    def bbox(self) -> BBox:
        """Map-frame bounding box (m) of everything the edit may touch."""
        raise NotImplementedError

    def _mask(self, spec: GridSpec, win: Window) -> BoolArray:
        raise NotImplementedError

    def rasterize(self, spec: GridSpec, clip: Window | None = None) -> tuple[Window, BoolArray]:
        """(window, mask): the cells the edit covers, ``mask[iy - iy0, ix - ix0]`` in the window.

        The window is the edit's bounding box on ``spec`` (clipped to the grid and to ``clip``);
        it may be empty when the edit lies outside.

        Raises:
            EditBoundsError: the edit reaches beyond the grid's edit bound or would cost more
                than :data:`MAX_RASTER_WORK` (see :func:`check_bounds`); nothing is computed.
        """
        check_bounds(self, spec)
        win = _spec_window(spec, self.bbox())
        if clip is not None:
            win = win.intersect(clip)
        if win.empty:
            return Window(0, 0, 0, 0), np.zeros((0, 0), dtype=np.bool_)
        return win, self._mask(spec, win)

    def to_json(self) -> dict[str, Any]:
        """The EDITS.json form (without author/id, which belong to the log)."""
        raise NotImplementedError


def _spec_window(spec: GridSpec, bbox: BBox) -> Window:
    """Cells touched by the bbox (world), also valid for rotated specs."""
    return spec.window(bbox)


def _grid_xy(spec: GridSpec, pts: Sequence[Point], win: Window) -> npt.NDArray[np.float64]:
    g = spec.world_to_grid(np.asarray(pts, dtype=np.float64).reshape(-1, 2))
    g[:, 0] -= win.ix0
    g[:, 1] -= win.iy0
    return np.ascontiguousarray(g)


def _pts_bbox(pts: Sequence[Point], pad: float = 0.0) -> BBox:
    a = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    return (
        float(a[:, 0].min() - pad),
        float(a[:, 1].min() - pad),
        float(a[:, 0].max() + pad),
        float(a[:, 1].max() + pad),
    )


@dataclass(frozen=True, slots=True)
class CellsEdit(Edit):
    """Paint the cells under each point (map frame, m)."""

    points: tuple[Point, ...] = ()
    op = "cells"

    def bbox(self) -> BBox:
        """Bounding box of the points (m)."""
        return _pts_bbox(self.points)

    def _mask(self, spec: GridSpec, win: Window) -> BoolArray:
        g = np.floor(_grid_xy(spec, self.points, win)).astype(np.int64)
        m = np.zeros((win.height, win.width), dtype=np.bool_)
        ok = (g[:, 0] >= 0) & (g[:, 0] < win.width) & (g[:, 1] >= 0) & (g[:, 1] < win.height)
        m[g[ok, 1], g[ok, 0]] = True
        return m

    def to_json(self) -> dict[str, Any]:
        """The EDITS.json item of this edit."""
        return {
            "op": self.op,
            "action": self.action.value,
            "points": [list(p) for p in self.points],
        }


@dataclass(frozen=True, slots=True)
class StrokeEdit(Edit):
    """A brush stroke: the polyline through ``points`` widened to ``width`` (m)."""

    points: tuple[Point, ...] = ()
    width: float = 0.0
    op = "stroke"

    def bbox(self) -> BBox:
        """Bounding box of the stroke, half its width around the points (m)."""
        return _pts_bbox(self.points, self.width / 2.0)

    def _mask(self, spec: GridSpec, win: Window) -> BoolArray:
        return _capsules(spec, win, self.points, self.width / 2.0)

    def to_json(self) -> dict[str, Any]:
        """The EDITS.json item of this edit."""
        return {
            "op": self.op,
            "action": self.action.value,
            "points": [list(p) for p in self.points],
            "width": self.width,
        }


@dataclass(frozen=True, slots=True)
class LineEdit(Edit):
    """A wall: the segment ``start`` - ``end`` with ``thickness`` (m)."""

    start: Point = (0.0, 0.0)
    end: Point = (0.0, 0.0)
    thickness: float = 0.0
    op = "line"

    def bbox(self) -> BBox:
        """Bounding box of the segment, half its thickness around it (m)."""
        return _pts_bbox((self.start, self.end), self.thickness / 2.0)

    def _mask(self, spec: GridSpec, win: Window) -> BoolArray:
        return _capsules(spec, win, (self.start, self.end), self.thickness / 2.0)

    def to_json(self) -> dict[str, Any]:
        """The EDITS.json item of this edit."""
        return {
            "op": self.op,
            "action": self.action.value,
            "points": [list(self.start), list(self.end)],
            "thickness": self.thickness,
        }


@dataclass(frozen=True, slots=True)
class PolygonEdit(Edit):
    """The cells whose centres lie inside a polygon (map frame, m; even-odd rule)."""

    points: tuple[Point, ...] = ()
    op = "polygon"

    def bbox(self) -> BBox:
        """Bounding box of the vertices (m)."""
        return _pts_bbox(self.points)

    def _mask(self, spec: GridSpec, win: Window) -> BoolArray:
        g = _grid_xy(spec, self.points, win)
        return fill_polygon(g, win.width, win.height)

    def to_json(self) -> dict[str, Any]:
        """The EDITS.json item of this edit."""
        return {
            "op": self.op,
            "action": self.action.value,
            "points": [list(p) for p in self.points],
        }


@dataclass(frozen=True, slots=True)
class RectangleEdit(Edit):
    """An axis-aligned rectangle between two opposite corners (map frame, m)."""

    corner0: Point = (0.0, 0.0)
    corner1: Point = (0.0, 0.0)
    op = "rectangle"

    def corners(self) -> tuple[Point, Point, Point, Point]:
        """The four corners, counter-clockwise from the lowest x and y."""
        x0, x1 = sorted((self.corner0[0], self.corner1[0]))
        y0, y1 = sorted((self.corner0[1], self.corner1[1]))
        return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))

    def bbox(self) -> BBox:
        """Bounding box of the rectangle (m)."""
        return _pts_bbox(self.corners())

    def _mask(self, spec: GridSpec, win: Window) -> BoolArray:
        return fill_polygon(_grid_xy(spec, self.corners(), win), win.width, win.height)

    def to_json(self) -> dict[str, Any]:
        """The EDITS.json item of this edit."""
        return {
            "op": self.op,
            "action": self.action.value,
            "points": [list(self.corner0), list(self.corner1)],
        }


@dataclass(frozen=True, slots=True)
class CircleEdit(Edit):
    """A disc of ``radius`` around ``center`` (map frame, m)."""

    center: Point = (0.0, 0.0)
    radius: float = 0.0
    op = "circle"

    def bbox(self) -> BBox:
        """Bounding box of the disc (m)."""
        return _pts_bbox((self.center,), self.radius)

    def _mask(self, spec: GridSpec, win: Window) -> BoolArray:
        c = _grid_xy(spec, (self.center,), win)[0]
        r = self.radius / spec.resolution
        yy, xx = np.ogrid[0 : win.height, 0 : win.width]
        return np.asarray((xx + 0.5 - c[0]) ** 2 + (yy + 0.5 - c[1]) ** 2 <= r * r)

    def to_json(self) -> dict[str, Any]:
        """The EDITS.json item of this edit."""
        return {
            "op": self.op,
            "action": self.action.value,
            "center": list(self.center),
            "radius": self.radius,
        }


# ---------------------------------------------------------------------------------------------
# rasterisation kernels (cell coordinates of the window: cell (i, j) covers [i, i+1) x [j, j+1))
# ---------------------------------------------------------------------------------------------
@njit(cache=True)
def _fill_polygon(g: npt.NDArray[np.float64], w: int, h: int, out: npt.NDArray[np.bool_]) -> None:
    n = g.shape[0]
    xs = np.empty(n, dtype=np.float64)
    for r in range(h):
        yc = r + 0.5
        k = 0
        for i in range(n):
            x0, y0 = g[i, 0], g[i, 1]
            j = i + 1 if i + 1 < n else 0
            x1, y1 = g[j, 0], g[j, 1]
            if (y0 <= yc) != (y1 <= yc):
                xs[k] = x0 + (yc - y0) * (x1 - x0) / (y1 - y0)
                k += 1
        if k < 2:
            continue
        s = np.sort(xs[:k])
        for p in range(0, k - 1, 2):
            # centres ix + 0.5 in [s[p], s[p + 1])
            a = math.ceil(s[p] - 0.5)
            b = math.ceil(s[p + 1] - 0.5)
            a = max(a, 0)
            b = min(b, w)
            for ix in range(a, b):
                out[r, ix] = True


def fill_polygon(g: npt.ArrayLike, width: int, height: int) -> BoolArray:
    """Cells of a width x height grid whose centre lies inside a polygon in cell coordinates.

    Even-odd rule, scanline per row (numba): O(rows x edges + filled cells).
    """
    pts = np.ascontiguousarray(np.asarray(g, dtype=np.float64).reshape(-1, 2))
    out = np.zeros((height, width), dtype=np.bool_)
    if len(pts) >= 3 and width > 0 and height > 0:
        _fill_polygon(pts, int(width), int(height), out)
    return out


@njit(cache=True)
def _capsule(
    g0x: float, g0y: float, g1x: float, g1y: float, r: float, out: npt.NDArray[np.bool_]
) -> None:
    h, w = out.shape
    x_lo = max(0, math.floor(min(g0x, g1x) - r - 1))
    x_hi = min(w, math.ceil(max(g0x, g1x) + r + 1))
    y_lo = max(0, math.floor(min(g0y, g1y) - r - 1))
    y_hi = min(h, math.ceil(max(g0y, g1y) + r + 1))
    dx = g1x - g0x
    dy = g1y - g0y
    ll = dx * dx + dy * dy
    r2 = r * r
    for iy in range(y_lo, y_hi):
        cy = iy + 0.5
        for ix in range(x_lo, x_hi):
            cx = ix + 0.5
            t = 0.0
            if ll > 0.0:
                t = ((cx - g0x) * dx + (cy - g0y) * dy) / ll
                t = min(1.0, max(0.0, t))
            ex = g0x + t * dx - cx
            ey = g0y + t * dy - cy
            if ex * ex + ey * ey <= r2:
                out[iy, ix] = True


def _capsules(spec: GridSpec, win: Window, pts: Sequence[Point], half_width: float) -> BoolArray:
    g = _grid_xy(spec, pts, win)
    out = np.zeros((win.height, win.width), dtype=np.bool_)
    r = half_width / spec.resolution
    segs = [(g[i], g[i + 1]) for i in range(len(g) - 1)] or [(g[0], g[0])]
    for a, b in segs:
        if r > 0:
            _capsule(float(a[0]), float(a[1]), float(b[0]), float(b[1]), r, out)
        cells = trace_cells(
            float(a[0]), float(a[1]), float(b[0]), float(b[1]), win.width, win.height
        )
        if len(cells):
            out[cells[:, 1], cells[:, 0]] = True
    return out


# ---------------------------------------------------------------------------------------------
# JSON form (pydantic) and the published schema
# ---------------------------------------------------------------------------------------------
Finite = Annotated[float, Field(allow_inf_nan=False, strict=True)]
Coord = Annotated[float, Field(allow_inf_nan=False, strict=True, ge=-MAX_COORD_M, le=MAX_COORD_M)]
Size = Annotated[float, Field(allow_inf_nan=False, strict=True, ge=0.0, le=MAX_SIZE_M)]
XY = tuple[Coord, Coord]
ActionName = Literal["occupy", "free", "unknown", "keepout", "clear"]


class _EditModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    action: ActionName = Field(description="what the edit does to the cells it covers")
    author: str | None = Field(
        default=None,
        max_length=200,
        description="who made the edit (defaults to the request's author)",
    )
    id: int | None = Field(default=None, description="log id (output only; ignored on input)")
    time: Finite | None = Field(
        default=None, description="UNIX time (output only; ignored on input)"
    )
    active: bool | None = Field(default=None, description="false once undone (output only)")


class CellsModel(_EditModel):
    """The cells under each point."""

    op: Literal["cells"]
    points: list[XY] = Field(
        min_length=1, max_length=MAX_POINTS, description="[[x, y], ...] map-frame metres"
    )


class StrokeModel(_EditModel):
    """A polyline drawn with a brush of ``width`` metres."""

    op: Literal["stroke"]
    points: list[XY] = Field(
        min_length=1, max_length=MAX_POINTS, description="[[x, y], ...] map-frame metres"
    )
    width: Size = Field(default=0.0, description="brush width (m); 0: one cell wide")


class LineModel(_EditModel):
    """A segment of ``thickness`` metres (a wall)."""

    op: Literal["line"]
    points: list[XY] = Field(min_length=2, max_length=2, description="[[x0, y0], [x1, y1]] (m)")
    thickness: Size = Field(default=0.0, description="wall thickness (m); 0: one cell")


class PolygonModel(_EditModel):
    """A closed polygon (even-odd rule)."""

    op: Literal["polygon"]
    points: list[XY] = Field(
        min_length=3, max_length=MAX_POINTS, description="[[x, y], ...] map-frame metres"
    )


class RectangleModel(_EditModel):
    """An axis-aligned rectangle given by two opposite corners."""

    op: Literal["rectangle"]
    points: list[XY] = Field(min_length=2, max_length=2, description="two opposite corners (m)")


class CircleModel(_EditModel):
    """A disc."""

    op: Literal["circle"]
    center: XY = Field(description="[x, y] map-frame metres")
    radius: Size = Field(gt=0.0, description="radius (m)")


EditModel = Annotated[
    CellsModel | StrokeModel | LineModel | PolygonModel | RectangleModel | CircleModel,
    Field(discriminator="op"),
]


class EditsFile(BaseModel):
    """EDITS.json: human edits of a map, in map-frame metres, applied in order."""

    model_config = ConfigDict(extra="forbid", title="augmap EDITS.json")
    edits: list[EditModel] = Field(description="the edits, oldest first")


_ONE = TypeAdapter(EditModel)


def _pt(p: tuple[float, float]) -> Point:
    # + 0.0 turns -0.0 into 0.0: the same edit has one JSON form
    return (float(p[0]) + 0.0, float(p[1]) + 0.0)


def _pts(points: list[tuple[float, float]]) -> tuple[Point, ...]:
    return tuple(_pt(p) for p in points)


def edit_from_model(m: BaseModel) -> Edit:
    """The :class:`Edit` value of a validated EDITS.json model."""
    a = Action(m.action)  # type: ignore[attr-defined]
    if isinstance(m, CellsModel):
        return CellsEdit(a, _pts(m.points))
    if isinstance(m, StrokeModel):
        return StrokeEdit(a, _pts(m.points), float(m.width) + 0.0)
    if isinstance(m, LineModel):
        p0, p1 = m.points
        return LineEdit(a, _pt(p0), _pt(p1), float(m.thickness) + 0.0)
    if isinstance(m, PolygonModel):
        return PolygonEdit(a, _pts(m.points))
    if isinstance(m, RectangleModel):
        p0, p1 = m.points
        return RectangleEdit(a, _pt(p0), _pt(p1))
    if isinstance(m, CircleModel):
        return CircleEdit(a, _pt(m.center), float(m.radius))
    raise TypeError(f"not an edit model: {type(m).__name__}")


@dataclass(frozen=True, slots=True)
class ParsedEdit:
    """An edit from JSON with the author it names (None: the request's author)."""

    edit: Edit
    author: str | None


def _format_error(e: ValidationError, where: str) -> str:
    parts = []
    for err in e.errors()[:3]:
        loc = [str(x) for x in err["loc"]]
        # drop the discriminator tag pydantic inserts ("polygon") to name the real field
        if loc and loc[0] in ("cells", "stroke", "line", "polygon", "rectangle", "circle"):
            loc = loc[1:]
        field = ".".join(loc) or "(edit)"
        value = err.get("input")
        parts.append(f"{where}: field '{field}': {err['msg']} (got {short_repr(value)})")
    return "; ".join(parts)


def parse_edit(obj: Any, index: int = 0, source: str | None = None) -> ParsedEdit:
    """Validate one edit in JSON form; InputError names ``[source: ]edits[index]`` and the field."""
    where = f"{source}: edits[{index}]" if source else f"edits[{index}]"
    try:
        m = _ONE.validate_python(obj)
    except ValidationError as e:
        raise InputError(_format_error(e, where)) from None
    return ParsedEdit(edit_from_model(m), m.author)


def parse_edits(obj: Any, source: str | None = None) -> list[ParsedEdit]:
    """Validate ``{"edits": [...]}`` or a bare list of edits (the EDITS.json form).

    Args:
        obj: the decoded JSON.
        source: what to name in error messages (a file name); errors read
            ``SOURCE: edits[3]: field 'points.1.0': Input should be a finite number (got nan)``.
    """
    prefix = f"{source}: " if source else ""
    if isinstance(obj, dict):
        extra = set(obj) - {"edits", "$schema"}
        if "edits" not in obj:
            raise InputError(f"{prefix}missing key 'edits'")
        if extra:
            raise InputError(f"{prefix}unknown key(s) {', '.join(sorted(extra))}")
        items = obj["edits"]
    else:
        items = obj
    if not isinstance(items, list):
        raise InputError(f"{prefix}'edits' must be a list, got {type(items).__name__}")
    return [parse_edit(item, i, source) for i, item in enumerate(items)]


def load_edits_file(path: str | Path, max_bytes: int = MAX_JSON_BYTES) -> list[ParsedEdit]:
    """Read and validate an EDITS.json file (errors name the file, index and field).

    The file is read as bounded JSON (:func:`augmap.jsonio.loads_bounded`: at most
    ``max_bytes``, UTF-8, no NaN/inf or overflowing numbers, limited nesting).
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > max_bytes:
            raise InputError(
                f"{p}: the edits file has {size} bytes, more than the limit of {max_bytes}"
            )
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read edits file ({e.strerror})") from e
    from augmap.streams import check_text_head

    check_text_head(p, raw[:1024], "an edits file (JSON)")
    # non-finite numbers decode, to be refused below naming the edit and field
    doc = loads_bounded(raw, str(p), max_bytes, allow_overflow=True, allow_constants=True)
    return parse_edits(doc, source=str(p))


def edits_json_schema() -> dict[str, Any]:
    """The JSON Schema of EDITS.json (published as ``augmap/schemas/edits.schema.json``)."""
    schema = EditsFile.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "https://augmap.invalid/schemas/edits.schema.json"
    schema.setdefault("properties", {})["$schema"] = {"type": "string"}
    return schema


def write_schema(path: str | Path = SCHEMA_PATH) -> Path:
    """Regenerate the published schema file from the pydantic models."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(edits_json_schema(), indent=2, sort_keys=True) + "\n")
    return p


def edit_margin(spec: GridSpec) -> float:
    """Margin (m) of the edit bound around ``spec``: its longer side, at least MIN_MARGIN_M."""
    return max(MIN_MARGIN_M, *spec.size_m)


def edit_bound(spec: GridSpec) -> BBox:
    """The map-frame box every edit on ``spec`` must lie in (the grid's box plus the margin)."""
    m = edit_margin(spec)
    x0, y0, x1, y1 = spec.bbox()
    return (x0 - m, y0 - m, x1 + m, y1 + m)


def _segments_work(spec: GridSpec, pts: Sequence[Point], half_width: float) -> float:
    """Cells the capsule kernel visits for a polyline: per segment, its (clipped) box."""
    g = spec.world_to_grid(np.asarray(pts, dtype=np.float64).reshape(-1, 2))
    r = half_width / spec.resolution + 1.0
    a = g[:-1] if len(g) > 1 else g
    b = g[1:] if len(g) > 1 else g
    x0 = np.clip(np.minimum(a[:, 0], b[:, 0]) - r, 0, spec.width)
    x1 = np.clip(np.maximum(a[:, 0], b[:, 0]) + r, 0, spec.width)
    y0 = np.clip(np.minimum(a[:, 1], b[:, 1]) - r, 0, spec.height)
    y1 = np.clip(np.maximum(a[:, 1], b[:, 1]) + r, 0, spec.height)
    boxes = float(((x1 - x0 + 1) * (y1 - y0 + 1)).sum())
    trace = float((np.abs(b - a).sum(axis=1) + 3).sum())
    return boxes + trace


def raster_work(edit: Edit, spec: GridSpec) -> float:
    """About how many cells rasterising ``edit`` on ``spec`` visits (an upper bound).

    Only meaningful for an edit inside the edit bound (:func:`check_bounds` checks that first).
    """
    win = spec.window(edit.bbox())
    cells = float(max(win.width, 0) * max(win.height, 0))
    if isinstance(edit, CellsEdit):
        return float(len(edit.points))
    if isinstance(edit, StrokeEdit):
        return _segments_work(spec, edit.points, edit.width / 2.0)
    if isinstance(edit, LineEdit):
        return _segments_work(spec, (edit.start, edit.end), edit.thickness / 2.0)
    if isinstance(edit, PolygonEdit):
        return cells + float(max(win.height, 0)) * len(edit.points)
    return cells + 4.0 * max(win.height, 0)


def check_bounds(edit: Edit, spec: GridSpec, where: str = "edit") -> None:
    """Refuse an edit that reaches beyond ``spec``'s edit bound or costs too much to draw.

    Raises:
        EditBoundsError: naming the edit's extent, the bound, or the work it would take.
    """
    x0, y0, x1, y1 = edit.bbox()
    bx0, by0, bx1, by1 = edit_bound(spec)
    if not (
        math.isfinite(x0 + y0 + x1 + y1) and x0 >= bx0 and y0 >= by0 and x1 <= bx1 and y1 <= by1
    ):
        raise EditBoundsError(
            f"{where}: the {edit.op} edit spans x {x0:.6g}..{x1:.6g}, y {y0:.6g}..{y1:.6g} m, "
            f"beyond the edit bound of this map (x {bx0:.6g}..{bx1:.6g}, y {by0:.6g}..{by1:.6g} "
            f"m: the map plus {edit_margin(spec):.6g} m on every side)"
        )
    work = raster_work(edit, spec)
    if work > MAX_RASTER_WORK:
        raise EditBoundsError(
            f"{where}: the {edit.op} edit would visit about {work:.3g} cells to draw, more than "
            f"the limit of {MAX_RASTER_WORK:.3g}: split it into smaller edits"
        )


#: Lengths (m) at or below this are zero: far below any grid, above float rounding of metres.
ZERO_LENGTH_M = 1e-9


def _polygon_area(pts: Sequence[Point]) -> float:
    a = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    a = a - a.mean(axis=0)  # centred: no cancellation far from the origin
    x, y = a[:, 0], a[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)


def check_shape(edit: Edit, where: str = "edit") -> None:
    """Refuse a degenerate shape: a line of zero length, a rectangle or polygon of zero area, a
    circle of zero radius (each would draw nothing a person meant, or one stray cell).

    Raises:
        InputError: naming the edit and what is degenerate about it.
    """
    z = ZERO_LENGTH_M
    if isinstance(edit, LineEdit):
        (x0, y0), (x1, y1) = edit.start, edit.end
        if math.hypot(x1 - x0, y1 - y0) <= z:
            raise InputError(
                f"{where}: the line has zero length (both ends at ({x0:.6g}, {y0:.6g}) m): "
                "give two different points"
            )
    elif isinstance(edit, RectangleEdit):
        (x0, y0), (x1, y1) = edit.corner0, edit.corner1
        if abs(x1 - x0) <= z or abs(y1 - y0) <= z:
            raise InputError(
                f"{where}: the rectangle has zero area (corners ({x0:.6g}, {y0:.6g}) and "
                f"({x1:.6g}, {y1:.6g}) m share an x or a y): give two opposite corners"
            )
    elif isinstance(edit, PolygonEdit):
        x0, y0, x1, y1 = _pts_bbox(edit.points)
        extent = max(x1 - x0, y1 - y0)
        if extent <= z or _polygon_area(edit.points) <= z * extent:
            raise InputError(
                f"{where}: the polygon of {len(edit.points)} points has zero area (its points "
                "lie on one line or on one point): give at least 3 points around an area"
            )
    elif isinstance(edit, CircleEdit) and not edit.radius > 0.0:
        raise InputError(f"{where}: the circle has radius {edit.radius!r} m: give a radius > 0")


def check_inside(edit: Edit, spec: GridSpec, where: str = "edit") -> Window:
    """The edit's window on ``spec``; InputError when its shape is degenerate
    (:func:`check_shape`), it is out of bounds (:func:`check_bounds`) or it covers no cell of
    the map."""
    check_shape(edit, where)
    x0, y0, x1, y1 = edit.bbox()
    mx0, my0, mx1, my1 = spec.bbox()
    apart = x1 < mx0 or x0 > mx1 or y1 < my0 or y0 > my1
    if not apart:
        check_bounds(edit, spec, where)
        win, mask = edit.rasterize(spec)
    if apart or win.empty or not mask.any():
        raise InputError(
            f"{where}: the {edit.op} edit covers no cell of the map (edit spans "
            f"x {x0:.3f}..{x1:.3f}, y {y0:.3f}..{y1:.3f}; the map spans "
            f"x {mx0:.3f}..{mx1:.3f}, y {my0:.3f}..{my1:.3f})"
        )
    return win


# ---------------------------------------------------------------------------------------------
# gaze selection
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class GazeHit:
    """Where a heading ray meets the floor: map-frame point, its cell, range along the ray."""

    point: Point
    cell: tuple[int, int]
    distance: float
    inside: bool


def gaze_cell(
    origin: npt.ArrayLike,
    direction: npt.ArrayLike,
    spec: GridSpec,
    floor_z: float = 0.0,
    max_range: float = 20.0,
) -> GazeHit | None:
    """Intersect a ray (map frame, z up) with the floor plane z = ``floor_z``.

    Args:
        origin: (3,) ray origin (the headset), metres.
        direction: (3,) ray direction (the wearer's heading); need not be unit length.
        spec: the grid whose cell is selected.
        floor_z: floor height (m).
        max_range: farthest hit accepted along the ray (m).

    Returns:
        The hit, or None when the ray does not point down to the floor within ``max_range``.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    if not (np.isfinite(o).all() and np.isfinite(d).all()):
        raise InputError(f"gaze ray must be finite, got origin {o.tolist()} direction {d.tolist()}")
    n = float(np.linalg.norm(d))
    if n == 0.0:
        raise InputError("gaze direction must not be zero")
    d = d / n
    if d[2] >= -1e-9:
        return None
    t = (floor_z - o[2]) / d[2]
    if t < 0 or t > max_range:
        return None
    p = o + t * d
    cell = spec.world_to_cell(p[:2].reshape(1, 2))[0]
    inside = bool(spec.contains(cell.reshape(1, 2))[0])
    return GazeHit((float(p[0]), float(p[1])), (int(cell[0]), int(cell[1])), float(t), inside)
