"""Human edits: values in map-frame metres, the ordered log with undo/redo, SQLite persistence."""

from augmap.edits.log import EditLog, EditRaster, EditRecord
from augmap.edits.ops import (
    Action,
    CellsEdit,
    CircleEdit,
    Edit,
    LineEdit,
    PolygonEdit,
    RectangleEdit,
    StrokeEdit,
    gaze_cell,
    parse_edits,
)

__all__ = [
    "Action",
    "CellsEdit",
    "CircleEdit",
    "Edit",
    "EditLog",
    "EditRaster",
    "EditRecord",
    "LineEdit",
    "PolygonEdit",
    "RectangleEdit",
    "StrokeEdit",
    "gaze_cell",
    "parse_edits",
]
