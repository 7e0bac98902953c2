"""Foxglove messages of augmap's state, built from plain arrays and session values.

Everything here is a pure function from numpy arrays, :class:`~augmap.grid.spec.GridSpec`,
objects and edit records to a message of the Foxglove SDK (``foxglove.messages``, protobuf on the
wire and in MCAP). Frames follow REP 105 as nav2 users know them: ``map`` (the session's grid
frame), ``odom``, ``base_link``, ``laser``, ``headset``.

The map grid (:func:`map_grid`) carries several fields per cell so one Foxglove 3D panel can
colour the same grid by any of them (see :data:`GRID_FIELDS`): the augmented occupancy (ROS
values, -1 unknown), the nav2 cost, the merge's source per cell, the class id of the object
covering the cell (0 none; names in :func:`class_table`) and the keep-out mask (0 / 100).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    Grid,
    KeyValuePair,
    LaserScan,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector2,
    Vector3,
)

from augmap.geometry import Pose2, matrix_to_quat
from augmap.grid.spec import GridSpec, Window

#: The fields of the map grid, in byte order within a cell: (name, numeric type).
GRID_FIELDS: tuple[tuple[str, PackedElementFieldNumericType], ...] = (
    ("occupancy", PackedElementFieldNumericType.Int8),
    ("cost", PackedElementFieldNumericType.Uint8),
    ("source", PackedElementFieldNumericType.Uint8),
    ("class_id", PackedElementFieldNumericType.Uint8),
    ("keepout", PackedElementFieldNumericType.Uint8),
)
GRID_FIELD_NAMES = tuple(name for name, _ in GRID_FIELDS)

#: Colours (r, g, b) per edit action, as the web editor draws them.
ACTION_COLOURS: dict[str, tuple[float, float, float]] = {
    "occupy": (0.10, 0.10, 0.10),
    "free": (0.20, 0.70, 0.30),
    "unknown": (0.55, 0.55, 0.55),
    "keepout": (0.90, 0.15, 0.15),
    "clear": (0.25, 0.45, 0.90),
}
LEVELS = {
    "debug": LogLevel.Debug,
    "info": LogLevel.Info,
    "warning": LogLevel.Warning,
    "error": LogLevel.Error,
    "fatal": LogLevel.Fatal,
}


def timestamp(t_ns: int) -> Timestamp:
    """A Foxglove timestamp from integer nanoseconds."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def seconds_ns(t: float) -> int:
    """Seconds (float, e.g. UNIX or simulated time) to integer nanoseconds."""
    return int(round(float(t) * 1e9))


def pose_of(x: float, y: float, z: float = 0.0, quat: Sequence[float] | None = None) -> Pose:
    """A Foxglove pose; ``quat`` is (x, y, z, w), identity when omitted."""
    q = (0.0, 0.0, 0.0, 1.0) if quat is None else tuple(float(v) for v in quat)
    return Pose(
        position=Vector3(x=float(x), y=float(y), z=float(z)),
        orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _pose2_xyzq(p: Pose2, z: float) -> tuple[float, float, float, tuple[float, ...]]:
    return p.x, p.y, z, (0.0, 0.0, math.sin(p.yaw / 2.0), math.cos(p.yaw / 2.0))


def _matrix_xyzq(m: npt.ArrayLike) -> tuple[float, float, float, tuple[float, ...]]:
    a = np.asarray(m, dtype=np.float64)
    q = matrix_to_quat(a[:3, :3])
    return float(a[0, 3]), float(a[1, 3]), float(a[2, 3]), tuple(float(v) for v in q)


def _xyzq(
    pose: Pose2 | npt.ArrayLike, z: float = 0.0
) -> tuple[float, float, float, tuple[float, ...]]:
    return _pose2_xyzq(pose, z) if isinstance(pose, Pose2) else _matrix_xyzq(pose)


def pose2_pose(p: Pose2, z: float = 0.0) -> Pose:
    """A planar pose as a Foxglove pose at height ``z``."""
    x, y, zz, q = _pose2_xyzq(p, z)
    return pose_of(x, y, zz, q)


def matrix_pose(m: npt.ArrayLike) -> Pose:
    """A 4 x 4 homogeneous transform as a Foxglove pose."""
    x, y, z, q = _matrix_xyzq(m)
    return pose_of(x, y, z, q)


# ---------------------------------------------------------------------------------------------
# the map grid
# ---------------------------------------------------------------------------------------------
def grid_message(
    spec: GridSpec,
    fields: Mapping[str, npt.NDArray[Any]],
    t_ns: int,
    types: Mapping[str, PackedElementFieldNumericType] | None = None,
) -> Grid:
    """One Grid of byte fields on ``spec``, cell (0, 0) at its pose.

    ``fields`` maps names to ``[iy, ix]`` arrays of one byte per cell (int8 or uint8); the grid
    holds them interleaved, one cell after another, rows from the origin, as Foxglove's ``Grid``
    and ``nav_msgs/OccupancyGrid`` order them. ``types`` overrides the numeric type per field
    (by default :data:`GRID_FIELDS`' type, else int8 or uint8 from the array's dtype).
    """
    names = list(fields)
    if not names:
        raise ValueError("grid_message: no fields")
    stacked = np.empty((spec.height, spec.width, len(names)), dtype=np.uint8)
    kinds = dict(GRID_FIELDS)
    kinds.update(types or {})
    packed = []
    for k, name in enumerate(names):
        a = np.asarray(fields[name])
        if a.shape != spec.shape:
            raise ValueError(f"grid field {name!r}: shape {a.shape} is not the spec's {spec.shape}")
        if a.dtype not in (np.int8, np.uint8):
            raise ValueError(f"grid field {name!r}: expected int8 or uint8, got {a.dtype}")
        stacked[:, :, k] = a.view(np.uint8)
        signed = PackedElementFieldNumericType.Int8
        unsigned = PackedElementFieldNumericType.Uint8
        kind = kinds.get(name, signed if a.dtype == np.int8 else unsigned)
        packed.append(PackedElementField(name=name, offset=k, type=kind))
    ox, oy, yaw = spec.origin
    return Grid(
        timestamp=timestamp(t_ns),
        frame_id=spec.frame_id,
        pose=pose_of(ox, oy, 0.0, (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))),
        column_count=spec.width,
        cell_size=Vector2(x=spec.resolution, y=spec.resolution),
        row_stride=spec.width * len(names),
        cell_stride=len(names),
        fields=packed,
        data=stacked.tobytes(),
    )


def window_spec(spec: GridSpec, win: Window) -> GridSpec:
    """The spec of a window of ``spec``: same resolution and frame, origin at its corner cell."""
    ox, oy, yaw = spec.origin
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = win.ix0 * spec.resolution, win.iy0 * spec.resolution
    return GridSpec(
        spec.resolution,
        win.width,
        win.height,
        (ox + c * dx - s * dy, oy + s * dx + c * dy, yaw),
        spec.frame_id,
    )


def class_table(objects: Iterable[Any]) -> dict[str, int]:
    """Class name -> class id (1, 2, ... in sorted name order; 0 is "no object")."""
    names = sorted({str(o.class_name) for o in objects})
    return {name: k + 1 for k, name in enumerate(names[:255])}


def class_layer(
    spec: GridSpec, objects: Sequence[Any], table: Mapping[str, int]
) -> npt.NDArray[np.uint8]:
    """uint8 ``[iy, ix]``: the class id of the object covering each cell (0 none).

    Objects are painted in the given order, so a later object covers an earlier one where they
    overlap (a lamp on a night stand shows as the lamp).
    """
    from augmap.edits.ops import Action, PolygonEdit

    out = np.zeros(spec.shape, dtype=np.uint8)
    for o in objects:
        cid = table.get(str(o.class_name), 0)
        if not cid:
            continue
        win, mask = PolygonEdit(Action.OCCUPY, tuple(o.polygon)).rasterize(spec)
        if not win.empty:
            out[win.slices][mask] = cid
    return out


def map_grid(
    spec: GridSpec,
    occupancy: npt.NDArray[np.int8],
    cost: npt.NDArray[np.uint8],
    source: npt.NDArray[np.uint8],
    class_id: npt.NDArray[np.uint8],
    keepout: npt.NDArray[Any],
    t_ns: int,
) -> Grid:
    """The ``/augmap/map`` grid: the five :data:`GRID_FIELDS` of every cell of ``spec``."""
    keep = np.asarray(keepout)
    keep_u8 = np.where(keep > 0, 100, 0).astype(np.uint8) if keep.dtype != np.uint8 else keep
    return grid_message(
        spec,
        {
            "occupancy": np.asarray(occupancy, dtype=np.int8),
            "cost": np.asarray(cost, dtype=np.uint8),
            "source": np.asarray(source, dtype=np.uint8),
            "class_id": np.asarray(class_id, dtype=np.uint8),
            "keepout": keep_u8,
        },
        t_ns,
    )


def decode_grid(
    data: bytes, column_count: int, cell_stride: int, offset: int, signed: bool = False
) -> npt.NDArray[Any]:
    """One field of a Grid's data as an ``[iy, ix]`` array (the inverse of :func:`grid_message`)."""
    raw = np.frombuffer(data, dtype=np.uint8)
    rows = raw.size // (column_count * cell_stride)
    a = raw.reshape(rows, column_count, cell_stride)[:, :, offset]
    return a.view(np.int8) if signed else a.copy()


# ---------------------------------------------------------------------------------------------
# the scene
# ---------------------------------------------------------------------------------------------
def _colour(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _pt(x: float, y: float, z: float) -> Point3:
    return Point3(x=float(x), y=float(y), z=float(z))


def _meta(items: Mapping[str, object]) -> list[KeyValuePair]:
    return [KeyValuePair(key=str(k), value=str(v)) for k, v in items.items() if v is not None]


def _loop(
    points: Sequence[Sequence[float]], z: float, rgb: tuple[float, float, float], width: float
) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop,
        pose=pose_of(0, 0, 0),
        thickness=width,
        scale_invariant=False,
        points=[_pt(p[0], p[1], z) for p in points],
        color=_colour(rgb),
    )


def _strip(
    points: Sequence[Sequence[float]], z: float, rgb: tuple[float, float, float], width: float
) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineStrip,
        pose=pose_of(0, 0, 0),
        thickness=width,
        scale_invariant=False,
        points=[_pt(p[0], p[1], z) for p in points],
        color=_colour(rgb),
    )


def _label(
    x: float, y: float, z: float, text: str, rgb: tuple[float, float, float] = (1, 1, 1)
) -> TextPrimitive:
    return TextPrimitive(
        pose=pose_of(x, y, z),
        billboard=True,
        font_size=14.0,
        scale_invariant=True,
        color=_colour(rgb),
        text=text,
    )


def circle_points(cx: float, cy: float, r: float, n: int = 32) -> list[tuple[float, float]]:
    """``n`` points on a circle (a closed loop without its repeated first point)."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return [(cx + r * math.cos(a), cy + r * math.sin(a)) for a in t]


def ellipse_points(
    cx: float, cy: float, cov: npt.ArrayLike, sigma: float = 2.0, n: int = 32
) -> list[tuple[float, float]]:
    """The ``sigma`` contour of a 2 x 2 position covariance around (cx, cy)."""
    c = np.asarray(cov, dtype=np.float64).reshape(2, 2)
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    w = np.sqrt(np.clip(w, 0.0, None)) * sigma
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    pts = v @ np.vstack([w[0] * np.cos(t), w[1] * np.sin(t)])
    return [(cx + float(px), cy + float(py)) for px, py in pts.T]


def edit_outline(edit: Mapping[str, Any]) -> tuple[list[tuple[float, float]], bool]:
    """(points, closed) of an edit's JSON form: the outline a person drew."""
    op = edit.get("op")
    if op == "circle":
        cx, cy = edit["center"]
        return circle_points(float(cx), float(cy), float(edit["radius"])), True
    pts = [(float(p[0]), float(p[1])) for p in edit.get("points", [])]
    if op == "rectangle" and len(pts) == 2:
        (x0, y0), (x1, y1) = pts
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)], True
    return pts, op == "polygon"


def edit_entity(
    edit: Mapping[str, Any], frame_id: str, t_ns: int, resolution: float
) -> SceneEntity:
    """A scene entity for one edit record (its JSON form with id, author, time, action)."""
    action = str(edit.get("action", "occupy"))
    rgb = ACTION_COLOURS.get(action, (1.0, 0.0, 1.0))
    pts, closed = edit_outline(edit)
    z = 0.03 if action == "keepout" else 0.02
    lines: list[LinePrimitive] = []
    cubes: list[CubePrimitive] = []
    op = str(edit.get("op"))
    if op == "cells":
        cubes = [
            CubePrimitive(
                pose=pose_of(x, y, z),
                size=Vector3(x=resolution, y=resolution, z=0.01),
                color=_colour(rgb, 0.8),
            )
            for x, y in pts[:4096]
        ]
    elif closed:
        lines.append(_loop(pts, z, rgb, 0.04))
    else:
        width = float(edit.get("width", edit.get("thickness", 0.0)) or 0.0)
        lines.append(_strip(pts, z, rgb, max(width, 0.04)))
    texts = []
    if pts:
        texts.append(_label(pts[0][0], pts[0][1], z + 0.1, f"#{edit.get('id')} {action}", rgb))
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=frame_id,
        id=f"edit/{edit.get('id')}",
        frame_locked=True,
        metadata=_meta(
            {
                "kind": "edit",
                "edit_id": edit.get("id"),
                "author": edit.get("author"),
                "action": action,
                "op": op,
                "time": edit.get("time"),
            }
        ),
        lines=lines,
        cubes=cubes,
        texts=texts,
    )


def object_entity(
    obj: Any, frame_id: str, t_ns: int, rgb: tuple[float, float, float]
) -> SceneEntity:
    """A scene entity for an object footprint: its outline, a flat box and its class label."""
    poly = [(float(x), float(y)) for x, y in obj.polygon]
    a = np.asarray(poly)
    xmin, ymin = a.min(axis=0)
    xmax, ymax = a.max(axis=0)
    meta: dict[str, object] = {
        "kind": "object",
        "object_id": obj.id,
        "class": obj.class_name,
        "action": getattr(obj, "action", None),
    }
    for key in ("first_seen", "last_seen", "times_seen", "score"):
        if hasattr(obj, key):
            meta[key] = getattr(obj, key)
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=frame_id,
        id=f"object/{obj.id}",
        frame_locked=True,
        metadata=_meta(meta),
        lines=[_loop(poly, 0.05, rgb, 0.03)],
        cubes=[
            CubePrimitive(
                pose=pose_of((xmin + xmax) / 2, (ymin + ymax) / 2, 0.025),
                size=Vector3(x=float(xmax - xmin), y=float(ymax - ymin), z=0.05),
                color=_colour(rgb, 0.35),
            )
        ],
        texts=[_label(float(a[:, 0].mean()), float(a[:, 1].mean()), 0.3, str(obj.class_name), rgb)],
    )


def path_entity(
    name: str, points: Sequence[Sequence[float]], frame_id: str, t_ns: int
) -> SceneEntity:
    """The planned path as a line strip (``plan/<name>``)."""
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=frame_id,
        id=f"plan/{name}",
        frame_locked=True,
        metadata=_meta({"kind": "plan", "waypoints": len(points)}),
        lines=[_strip(points, 0.06, (0.10, 0.55, 1.0), 0.05)],
    )


def loop_entity(
    k: int, a: Sequence[float], b: Sequence[float], frame_id: str, t_ns: int
) -> SceneEntity:
    """An accepted loop closure: the segment between the two poses it joins (``loop/<k>``)."""
    line = LinePrimitive(
        type=LinePrimitiveLineType.LineList,
        pose=pose_of(0, 0, 0),
        thickness=0.04,
        scale_invariant=False,
        points=[_pt(a[0], a[1], 0.08), _pt(b[0], b[1], 0.08)],
        color=_colour((0.85, 0.2, 0.85)),
    )
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=frame_id,
        id=f"loop/{k}",
        frame_locked=True,
        metadata=_meta({"kind": "loop_closure"}),
        lines=[line],
    )


@dataclass(frozen=True)
class PersonState:
    """A tracked person for the scene: position, velocity, position covariance, radius."""

    id: str
    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    cov: tuple[tuple[float, float], tuple[float, float]] | None = None
    radius: float = 0.3
    predicted: tuple[tuple[float, float], ...] = ()


def person_entity(p: PersonState, frame_id: str, t_ns: int) -> SceneEntity:
    """A person: a disc of their radius, the predicted covariance ellipse and track."""
    rgb = (1.0, 0.60, 0.05)
    lines = [_loop(circle_points(p.x, p.y, p.radius, 24), 0.04, rgb, 0.03)]
    if p.cov is not None:
        lines.append(_loop(ellipse_points(p.x, p.y, p.cov), 0.045, (1.0, 0.85, 0.2), 0.02))
    if p.predicted:
        lines.append(_strip([(p.x, p.y), *p.predicted], 0.05, (1.0, 0.85, 0.2), 0.02))
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=frame_id,
        id=f"person/{p.id}",
        frame_locked=True,
        metadata=_meta(
            {"kind": "person", "person_id": p.id, "speed": f"{math.hypot(p.vx, p.vy):.2f}"}
        ),
        lines=lines,
        texts=[_label(p.x, p.y, 1.9, f"person {p.id}", rgb)],
    )


def scene_update(
    entities: Sequence[SceneEntity],
    t_ns: int,
    replace: bool = True,
    delete_ids: Sequence[str] = (),
) -> SceneUpdate:
    """A scene update; ``replace`` first deletes every earlier entity (a full snapshot), else
    the entities named in ``delete_ids`` are deleted and the given ones added or replaced."""
    ts = timestamp(t_ns)
    if replace:
        deletions = [SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All, id="")]
    else:
        deletions = [
            SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.MatchingId, id=i)
            for i in delete_ids
        ]
    return SceneUpdate(deletions=deletions, entities=list(entities))


def mesh_entity(
    vertices: npt.ArrayLike,
    faces: npt.ArrayLike,
    transform: npt.ArrayLike | None,
    frame_id: str,
    t_ns: int,
    max_faces: int = 200_000,
) -> SceneEntity:
    """The headset's spatial mesh as an indexed triangle list, placed by ``transform`` (4 x 4).

    Meshes with more than ``max_faces`` triangles are thinned by keeping every k-th face (a
    picture, not a model: the metadata says how many were kept of how many).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    total = len(f)
    if total > max_faces:
        f = f[:: math.ceil(total / max_faces)]
    used, inverse = np.unique(f.ravel(), return_inverse=True)
    pts = v[used]
    pose = matrix_pose(np.eye(4) if transform is None else transform)
    return SceneEntity(
        timestamp=timestamp(t_ns),
        frame_id=frame_id,
        id="hmd/mesh",
        frame_locked=True,
        metadata=_meta({"kind": "mesh", "triangles": len(f), "triangles_in_mesh": total}),
        triangles=[
            TriangleListPrimitive(
                pose=pose,
                points=[_pt(x, y, z) for x, y, z in pts],
                color=_colour((0.55, 0.75, 0.95), 0.6),
                indices=[int(i) for i in inverse],
            )
        ],
    )


# ---------------------------------------------------------------------------------------------
# transforms, poses, scans, logs
# ---------------------------------------------------------------------------------------------
def frame_transform(
    parent: str, child: str, pose: Pose2 | npt.ArrayLike, t_ns: int, z: float = 0.0
) -> FrameTransform:
    """parent -> child from a planar pose or a 4 x 4 matrix."""
    x, y, zz, q = _xyzq(pose, z)
    return FrameTransform(
        timestamp=timestamp(t_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=x, y=y, z=zz),
        rotation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def frame_transforms(items: Sequence[FrameTransform]) -> FrameTransforms:
    """Several transforms in one ``/tf`` message."""
    return FrameTransforms(transforms=list(items))


def pose_in_frame(frame_id: str, pose: Pose2 | npt.ArrayLike, t_ns: int) -> PoseInFrame:
    """A pose stamped in a frame (``/robot/pose``, ``/hmd/pose``)."""
    x, y, z, q = _xyzq(pose)
    return PoseInFrame(timestamp=timestamp(t_ns), frame_id=frame_id, pose=pose_of(x, y, z, q))


def laser_scan(
    frame_id: str,
    ranges: npt.ArrayLike,
    angle_min: float,
    angle_increment: float,
    t_ns: int,
    max_range: float | None = None,
) -> LaserScan:
    """A planar scan in its sensor frame; readings at or beyond ``max_range`` become +inf."""
    r = np.asarray(ranges, dtype=np.float64).ravel()
    if max_range is not None:
        r = np.where(r >= max_range, np.inf, r)
    n = len(r)
    return LaserScan(
        timestamp=timestamp(t_ns),
        frame_id=frame_id,
        pose=pose_of(0, 0, 0),
        start_angle=float(angle_min),
        end_angle=float(angle_min + angle_increment * max(n - 1, 0)),
        ranges=r.tolist(),
        intensities=[],
    )


def log_message(text: str, t_ns: int, level: str = "info", name: str = "augmap") -> Log:
    """A line for Foxglove's log panel."""
    return Log(
        timestamp=timestamp(t_ns), level=LEVELS.get(level, LogLevel.Info), message=text, name=name
    )
