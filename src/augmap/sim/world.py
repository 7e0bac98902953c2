"""Simulated 3D worlds with ground truth: rooms, labelled objects, materials, people, changes.

(Over 800 lines on purpose: the world file format is one schema, every field's reader, check
and default beside the world model it fills and its ground truth, so the format reads from one
place; docs/world-format.md describes it.)

A world is a rectangular room (walls with door gaps, floor, ceiling) holding labelled objects
made of boxes, cylinders and meshes. Everything is in the ``map`` frame of REP 103 (x, y on the
floor, z up, metres, radians); the room's interior spans ``[0, size_x] x [0, size_y]``.

Materials: ``opaque`` objects are seen by every sensor; ``glass`` is invisible to the 2D LiDAR,
to depth cameras and to the headset's depth-based spatial mesh, but it is real: it is in the
ground truth, people see it (and draw it as an edit), and the robot collides with it.

Ground truth is the 2D occupancy of everything between ``z_min = 0.05`` m and the robot's height
``z_max = 1.3`` m (so a table top at 0.75 m counts, the floor does not), plus each object's
footprint polygon (shapely) and class.

World file format (YAML, ``format: 1``)::

    format: 1
    name: classroom
    room:
      size: [9.0, 5.5]            # interior x and y extent (m); the room is [0, 9] x [0, 5.5]
      height: 2.8                 # ceiling height (m)
      wall_thickness: 0.15        # walls are built outside the interior
      doors:                      # gaps in the walls
        - {wall: south, at: 7.9, width: 0.9, height: 2.1}
          # wall: south (y = 0) | north (y = size_y) | west (x = 0) | east (x = size_x)
          # at: the gap's centre along the wall (x for south/north, y for west/east)
    objects:
      - id: table_1               # unique name
        class: table              # semantic class (free text; used by detectors and the report)
        shape: table              # box | cylinder | table | chair | mesh
        pose: [2.0, 1.6, 0.0]     # x, y of the footprint centre (m), yaw (rad)
        size: [1.2, 0.6, 0.75]    # length (along the object's x), width, height (m)
        leg: 0.05                 # table / chair only: leg section (m), default 0.05 / 0.03
        z: 0.0                    # optional: height of the object's base above the floor
        material: opaque          # opaque | glass
      - {id: bin_1, class: bin, shape: cylinder, pose: [0.4, 5.1, 0], size: [0.3, 0.3, 0.5]}
      - {id: statue, class: statue, shape: mesh, file: statue.stl, pose: [1, 1, 0], scale: 1.0}
          # file: relative to the YAML; its z axis is up and its base sits at z = 0
    people:                       # pedestrians during the patrol (in the demo they stop
                                  # while the robot stands in their way, as people do)
      - id: student_1
        path: [[8.0, 0.6], [8.0, 4.8]]   # way points (m)
        speed: 1.2                # m/s
        start: 3.0                # seconds after the patrol starts
        mode: pingpong            # pingpong (there and back) | cycle (closed loop) | once
        radius: 0.22              # body radius (m)
        height: 1.7
    changes:                      # scripted changes, seconds after the patrol starts
      - {time: 25.0, action: move, object: chair_3, pose: [3.0, 2.2, 0.3]}
      - {time: 40.0, action: add, object: {id: bag_1, class: bag, shape: box,
                                           pose: [5.6, 2.3, 0.4], size: [0.35, 0.25, 0.4]}}
      - {time: 60.0, action: remove, object: bin_1}
    robot:
      start: [0.8, 0.8, 0.0]      # x, y, yaw of the robot when the world starts
      radius: 0.2                 # footprint radius (m), for collisions and inflation
      explore: [[...], ...]       # the route the robot maps along (way points, m)
      patrol: [[...], ...]        # patrol way points, visited in a loop (m)
    hmd:                          # the headset wearer during mapping
      path: [[...], ...]
      speed: 0.7
      start: 0.0                  # seconds after the mapping starts
    edits:                        # scripted human edits, as in ``augmap merge --edits`` JSON
      - {op: line, action: occupy, points: [[6.5, 3.6], [6.5, 5.5]], thickness: 0.05,
         author: wearer, time: 20.0}   # time: seconds after the mapping starts

Every error names the file, the line, the key path and the offending value.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import yaml

from augmap import limits
from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.grid.spec import GridSpec
from augmap.typing import FloatArray, I8Array

Material = Literal["opaque", "glass"]
MATERIALS: tuple[str, ...] = ("opaque", "glass")
SHAPES: tuple[str, ...] = ("box", "cylinder", "table", "chair", "shelf", "mesh")
WALLS: tuple[str, ...] = ("south", "north", "west", "east")
PERSON_MODES: tuple[str, ...] = ("pingpong", "cycle", "once")
ACTIONS: tuple[str, ...] = ("add", "move", "remove")
BAND: tuple[float, float] = (0.05, 1.3)
STRUCTURE_CLASSES: tuple[str, ...] = ("wall", "floor", "ceiling")
Point = tuple[float, float]


# ----------------------------------------------------------------------------------------------
# Geometry of objects


@dataclass(frozen=True, slots=True)
class Part:
    """One primitive of an object, in the object's frame (x along its length, z up, metres).

    ``kind`` is ``box`` (``size`` = full extents, ``centre`` its centre), ``cylinder`` (vertical;
    ``size`` = (diameter, diameter, height)) or ``mesh`` (``vertices``/``faces`` in object frame).
    """

    kind: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    vertices: FloatArray | None = None
    faces: npt.NDArray[np.int64] | None = None

    @property
    def z_range(self) -> tuple[float, float]:
        """(zmin, zmax) of the object (m)."""
        if self.kind == "mesh" and self.vertices is not None:
            return float(self.vertices[:, 2].min()), float(self.vertices[:, 2].max())
        return self.centre[2] - self.size[2] / 2.0, self.centre[2] + self.size[2] / 2.0


@dataclass(frozen=True)
class WorldObject:
    """A labelled object: class, shape, pose, size and material.

    Attributes:
        id: unique name in the world.
        cls: semantic class.
        shape: box | cylinder | table | chair | mesh.
        pose: footprint centre and heading on the floor (map frame).
        size: (length, width, height) in metres; a mesh's is its bounding box after scaling.
        material: opaque | glass.
        z: height of the base above the floor (m).
        leg: leg section of tables and chairs (m).
        mesh_vertices, mesh_faces: a mesh object's geometry in its own frame (z up, base z = 0).
    """

    id: str
    cls: str
    shape: str
    pose: Pose2
    size: tuple[float, float, float]
    material: str = "opaque"
    z: float = 0.0
    leg: float = 0.05
    mesh_vertices: FloatArray | None = field(default=None, repr=False, compare=False)
    mesh_faces: npt.NDArray[np.int64] | None = field(default=None, repr=False, compare=False)
    levels: tuple[float, ...] = ()

    def shelf_levels(self) -> tuple[float, ...]:
        """A shelf's board heights (top surfaces above its base, m): ``levels`` or, by
        default, four boards evenly up to the top."""
        if self.levels:
            return self.levels
        h = self.size[2]
        return tuple(h * k / 4 for k in (1, 2, 3, 4))

    def moved(self, pose: Pose2) -> WorldObject:
        """The object at another pose."""
        return replace(self, pose=pose)

    def parts(self) -> list[Part]:
        """The primitives in the object's frame; tables and chairs are built from boxes."""
        sx, sy, sz = self.size
        z0 = self.z
        if self.shape == "box":
            return [Part("box", (0.0, 0.0, z0 + sz / 2), (sx, sy, sz))]
        if self.shape == "cylinder":
            return [Part("cylinder", (0.0, 0.0, z0 + sz / 2), (sx, sy, sz))]
        if self.shape == "mesh":
            assert self.mesh_vertices is not None and self.mesh_faces is not None
            v = self.mesh_vertices.copy()
            v[:, 2] += z0
            return [Part("mesh", (0.0, 0.0, z0), (sx, sy, sz), v, self.mesh_faces)]
        leg = self.leg
        if self.shape == "shelf":
            # pallet rack / shelving: uprights at the ends and at most every 2.8 m, boards
            board = 0.05
            n_bays = max(1, math.ceil(sx / 2.8 - 1e-9))
            parts = []
            for k in range(n_bays + 1):
                cx = -sx / 2 + leg / 2 + k * (sx - leg) / n_bays
                for ey in (-1, 1):
                    cy = ey * (sy / 2 - leg / 2)
                    parts.append(Part("box", (cx, cy, z0 + sz / 2), (leg, leg, sz)))
            for lv in self.shelf_levels():
                top = min(lv, sz)
                b = min(board, top)
                parts.append(Part("box", (0.0, 0.0, z0 + top - b / 2), (sx, sy, b)))
            return parts
        if self.shape == "table":
            top = min(0.04, sz / 4)
            parts = [Part("box", (0.0, 0.0, z0 + sz - top / 2), (sx, sy, top))]
            leg_h = sz - top
            for ex in (-1, 1):
                for ey in (-1, 1):
                    cx = ex * (sx / 2 - leg / 2 - 0.02)
                    cy = ey * (sy / 2 - leg / 2 - 0.02)
                    parts.append(Part("box", (cx, cy, z0 + leg_h / 2), (leg, leg, leg_h)))
            return parts
        # chair: seat at 0.45 m (or half the height), a backrest along the -x edge, four legs.
        seat_z = min(0.45, sz * 0.5)
        seat_t = 0.04
        parts = [Part("box", (0.0, 0.0, z0 + seat_z - seat_t / 2), (sx, sy, seat_t))]
        back_t = 0.04
        back_h = sz - seat_z
        parts.append(
            Part("box", (-sx / 2 + back_t / 2, 0.0, z0 + seat_z + back_h / 2), (back_t, sy, back_h))
        )
        leg_h = seat_z - seat_t
        for ex in (-1, 1):
            for ey in (-1, 1):
                cx = ex * (sx / 2 - leg / 2)
                cy = ey * (sy / 2 - leg / 2)
                parts.append(Part("box", (cx, cy, z0 + leg_h / 2), (leg, leg, leg_h)))
        return parts

    @property
    def z_range(self) -> tuple[float, float]:
        """(zmin, zmax) over the object's parts (m)."""
        zs = [p.z_range for p in self.parts()]
        return min(z[0] for z in zs), max(z[1] for z in zs)

    def footprint(self, band: tuple[float, float] = BAND) -> Any:
        """The shapely polygon of the object's parts that reach into the height band (map frame).

        Returns an empty polygon when nothing of the object lies in the band. Mesh parts
        contribute the convex hull of their vertices inside the band.
        """
        from shapely import affinity
        from shapely.geometry import MultiPoint, Point, Polygon, box
        from shapely.ops import unary_union

        polys = []
        for p in self.parts():
            z0, z1 = p.z_range
            if z1 < band[0] or z0 > band[1]:
                continue
            if p.kind == "box":
                poly = box(
                    p.centre[0] - p.size[0] / 2,
                    p.centre[1] - p.size[1] / 2,
                    p.centre[0] + p.size[0] / 2,
                    p.centre[1] + p.size[1] / 2,
                )
            elif p.kind == "cylinder":
                poly = Point(p.centre[0], p.centre[1]).buffer(p.size[0] / 2, quad_segs=16)
            else:
                assert p.vertices is not None
                v = p.vertices
                inside = (v[:, 2] >= band[0]) & (v[:, 2] <= band[1])
                if inside.sum() < 3:
                    continue
                poly = MultiPoint([tuple(q) for q in v[inside, :2]]).convex_hull
                if not isinstance(poly, Polygon):
                    continue
            polys.append(poly)
        if not polys:
            return Polygon()
        shape = unary_union(polys)
        shape = affinity.rotate(shape, self.pose.yaw, origin=(0, 0), use_radians=True)
        return affinity.translate(shape, self.pose.x, self.pose.y)


@dataclass(frozen=True, slots=True)
class Wall:
    """A straight wall segment (a box): from ``start`` to ``end`` on the floor, centre line."""

    start: Point
    end: Point
    thickness: float
    height: float
    z: float = 0.0
    material: str = "opaque"

    def box(self) -> tuple[Pose2, tuple[float, float, float]]:
        """The wall as a box: centre pose and (length, thickness, height) in metres."""
        (x0, y0), (x1, y1) = self.start, self.end
        length = math.hypot(x1 - x0, y1 - y0)
        pose = Pose2((x0 + x1) / 2, (y0 + y1) / 2, math.atan2(y1 - y0, x1 - x0))
        return pose, (length, self.thickness, self.height)


@dataclass(frozen=True, slots=True)
class Door:
    """A gap in a wall, ``width`` wide and ``height`` high (a lintel closes it above).

    ``wall`` is ``south | north | west | east`` (a wall of the rectangular room, ``at`` along it)
    or ``point``: the gap is cut in the wall nearest to ``point`` (outer or interior), centred on
    the point's projection onto that wall's centre line.
    """

    wall: str
    at: float
    width: float
    height: float = 2.1
    point: Point | None = None


@dataclass(frozen=True, slots=True)
class InnerWall:
    """An interior wall: a straight slab from ``start`` to ``end`` (its centre line).

    ``height`` None reaches the ceiling; ``material`` glass makes a glass partition (invisible to
    the LiDAR, depth and the spatial mesh, real for collisions and the ground truth).
    """

    id: str
    start: Point
    end: Point
    thickness: float = 0.12
    height: float | None = None
    material: str = "opaque"


@dataclass(frozen=True)
class Hole:
    """A hole in the floor (a negative obstacle: a pit, a loading dock, an open hatch).

    The floor is missing inside ``outline`` down to ``depth`` metres; the ground truth counts
    the hole as not free and a robot whose footprint reaches over it has collided ("hole").
    """

    id: str
    outline: tuple[Point, ...]
    depth: float = 0.5

    def polygon(self) -> Any:
        """The outline as a shapely polygon."""
        from shapely.geometry import Polygon

        return Polygon(self.outline)


@dataclass(frozen=True)
class RunSettings:
    """Run settings a world may fix (None: the demo's defaults, or derived from the world).

    Attributes:
        mapping_time: simulated seconds the mapping phase may last at most (None: from the
            length of the exploration route and the wearer's path at their speeds).
        explore_speed, patrol_speed: the robot's cruise speed while mapping / patrolling (m/s).
        trial_timeout: seconds a patrol trial may take (None: from the leg's length).
        trials: patrol trials (legs of the loop).
        robot_height: top of the robot (m): the ground truth's height band ends there.
        camera_mount: (x, y, z) of the RGB-D camera on the robot (m).
        camera_pitch_deg: its downward tilt (degrees).
        lidar_height: height of the 2D LiDAR's scan plane (m).
    """

    mapping_time: float | None = None
    explore_speed: float | None = None
    patrol_speed: float | None = None
    trial_timeout: float | None = None
    trials: int | None = None
    robot_height: float | None = None
    camera_mount: tuple[float, float, float] | None = None
    camera_pitch_deg: float | None = None
    lidar_height: float | None = None


@dataclass(frozen=True)
class Person:
    """A pedestrian walking a scripted path at constant speed (times after the patrol starts)."""

    id: str
    path: tuple[Point, ...]
    speed: float = 1.2
    start: float = 0.0
    mode: str = "pingpong"
    radius: float = 0.22
    height: float = 1.7

    def state(self, t: float) -> tuple[float, float, float, float] | None:
        """(x, y, vx, vy) at time t (s after the patrol starts), or None when not in the room.

        This is the person walking without stopping; :class:`augmap.sim.agents.Pedestrians`
        adds giving way to the robot.
        """
        if t < self.start:
            return None
        return self.state_at((t - self.start) * self.speed)

    def state_at(self, s: float) -> tuple[float, float, float, float] | None:
        """(x, y, vx, vy) after walking s metres along the path (None: gone, for ``once``)."""
        pts = np.asarray(self.path, dtype=np.float64)
        if self.mode == "cycle":
            pts = np.vstack([pts, pts[:1]])
        seg = np.diff(pts, axis=0)
        lens = np.hypot(seg[:, 0], seg[:, 1])
        total = float(lens.sum())
        direction = 1.0
        if self.mode == "once":
            if s > total:
                return None
        elif self.mode == "cycle":
            s = math.fmod(s, total)
        else:
            s = math.fmod(s, 2 * total)
            if s > total:
                s = 2 * total - s
                direction = -1.0
        cum = np.concatenate([[0.0], np.cumsum(lens)])
        i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(lens) - 1)
        u = (s - cum[i]) / lens[i] if lens[i] > 0 else 0.0
        p = pts[i] + u * seg[i]
        v = direction * self.speed * seg[i] / max(lens[i], 1e-9)
        return float(p[0]), float(p[1]), float(v[0]), float(v[1])

    @property
    def kind(self) -> str:
        """``person`` or ``vehicle``."""
        return "person"

    @property
    def cls(self) -> str:
        """The semantic class the detector reports."""
        return "person"

    @property
    def reach(self) -> float:
        """Radius of the smallest circle around the body's centre that holds it (m)."""
        return self.radius

    def discs(self, x: float, y: float, heading: float) -> FloatArray:
        """Centres (K, 2) of the vertical cylinders of radius ``radius`` that make the body."""
        return np.array([[x, y]], dtype=np.float64)


@dataclass(frozen=True)
class Vehicle(Person):
    """A vehicle (forklift, cart, tug) driven along a scripted path by a driver.

    Its body is a box ``size`` = (length, width, height) along its heading, covered by
    ``ceil(length / width)`` vertical cylinders of radius ``radius`` (set from the size) in a
    row, so that sensors and collisions see a box-like body. The driver brakes for anything
    ahead and does not swerve (:class:`augmap.sim.agents.Pedestrians`).
    """

    size: tuple[float, float, float] = (2.2, 1.1, 2.1)
    vclass: str = "vehicle"

    @staticmethod
    def make(
        id: str,
        path: tuple[Point, ...],
        size: tuple[float, float, float] = (2.2, 1.1, 2.1),
        speed: float = 1.5,
        start: float = 0.0,
        mode: str = "pingpong",
        vclass: str = "vehicle",
    ) -> Vehicle:
        """A vehicle whose radius is that of the discs covering its body."""
        length, width, height = size
        n = max(1, math.ceil(length / width - 1e-9))
        radius = math.hypot(width / 2, length / (2 * n))
        return Vehicle(id, path, speed, start, mode, radius, height, size, vclass)

    @property
    def kind(self) -> str:
        """Agent kind: ``vehicle``."""
        return "vehicle"

    @property
    def cls(self) -> str:
        """Object class (``forklift``, ``cart``...)."""
        return self.vclass

    @property
    def n_discs(self) -> int:
        """Discs along the body that cover it."""
        return max(1, math.ceil(self.size[0] / self.size[1] - 1e-9))

    @property
    def reach(self) -> float:
        """Distance from the centre to a corner (m)."""
        return math.hypot(self.size[0] / 2, self.size[1] / 2)

    def discs(self, x: float, y: float, heading: float) -> FloatArray:
        """Centres (n, 2) of the covering discs at pose (x, y, heading)."""
        n = self.n_discs
        step = self.size[0] / n
        u = (np.arange(n) - (n - 1) / 2) * step
        return np.stack([x + u * math.cos(heading), y + u * math.sin(heading)], axis=1)

    def box(self, x: float, y: float, heading: float) -> Any:
        """The body's footprint (shapely polygon) at a pose."""
        return _rect(Pose2(x, y, heading), self.size[0], self.size[1])


@dataclass(frozen=True)
class Change:
    """A scripted change: ``add`` an object, ``move`` one to ``pose``, or ``remove`` one."""

    time: float
    action: str
    object_id: str
    obj: WorldObject | None = None
    pose: Pose2 | None = None


@dataclass(frozen=True)
class RobotSetup:
    """The robot: start pose, radius (m), exploration and patrol way points."""

    start: Pose2
    radius: float
    explore: tuple[Point, ...]
    patrol: tuple[Point, ...]


@dataclass(frozen=True)
class WearerSetup:
    """The headset wearer: the path walked, speed (m/s) and start time (s)."""

    path: tuple[Point, ...]
    speed: float = 0.7
    start: float = 0.0


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth on a grid.

    Attributes:
        spec: the grid.
        occupancy: int8 ``[iy, ix]``: 100 where anything lies in the band (walls, objects, glass),
            0 elsewhere inside the room, -1 outside the room's interior and walls.
        region: bool ``[iy, ix]``: the room's interior, where maps are compared.
        footprints: object id -> (class, shapely polygon) of each object in the band.
        band: the height band (m).
    """

    spec: GridSpec
    occupancy: I8Array
    region: npt.NDArray[np.bool_]
    footprints: dict[str, tuple[str, Any]]
    band: tuple[float, float]

    def object_mask(self, object_id: str) -> npt.NDArray[np.bool_]:
        """Cells covered by one object's footprint."""
        return rasterize(self.spec, [self.footprints[object_id][1]])


@dataclass(frozen=True)
class World:
    """A room with objects, people, scripted changes and the robot's and wearer's routes."""

    name: str
    size: tuple[float, float]
    height: float
    wall_thickness: float
    doors: tuple[Door, ...]
    objects: tuple[WorldObject, ...]
    people: tuple[Person, ...] = ()
    changes: tuple[Change, ...] = ()
    robot: RobotSetup = field(default_factory=lambda: RobotSetup(Pose2(0.5, 0.5, 0.0), 0.2, (), ()))
    hmd: WearerSetup = field(default_factory=lambda: WearerSetup(()))
    edits: tuple[dict[str, Any], ...] = ()
    source: Path | None = None
    outline: tuple[Point, ...] | None = None
    inner_walls: tuple[InnerWall, ...] = ()
    holes: tuple[Hole, ...] = ()
    vehicles: tuple[Vehicle, ...] = ()
    run: RunSettings = field(default_factory=RunSettings)

    # -- contents over time -----------------------------------------------------------------
    def objects_at(self, t: float | None) -> tuple[WorldObject, ...]:
        """The objects present ``t`` seconds after the patrol starts (None: before any change)."""
        objs = {o.id: o for o in self.objects}
        if t is None:
            return tuple(objs.values())
        for ch in sorted(self.changes, key=lambda c: c.time):
            if ch.time > t:
                break
            if ch.action == "add" and ch.obj is not None:
                objs[ch.obj.id] = ch.obj
            elif ch.action == "remove":
                objs.pop(ch.object_id, None)
            elif ch.action == "move" and ch.pose is not None and ch.object_id in objs:
                objs[ch.object_id] = objs[ch.object_id].moved(ch.pose)
        return tuple(objs.values())

    def all_objects(self) -> tuple[WorldObject, ...]:
        """Every object that ever exists (the initial ones, then those scripted changes add)."""
        extra = tuple(c.obj for c in self.changes if c.action == "add" and c.obj is not None)
        return self.objects + extra

    def classes(self) -> tuple[str, ...]:
        """Class names by class id: 0 is ``none``, then structure, objects and vehicles (sorted),
        ``person``."""
        names = {o.cls for o in self.all_objects()} | {v.cls for v in self.vehicles}
        obj = sorted(names - set(STRUCTURE_CLASSES) - {"person"})
        return ("none", *STRUCTURE_CLASSES, *obj, "person")

    @property
    def agents(self) -> tuple[Person, ...]:
        """Everything that moves on its own: the vehicles, then the people."""
        return (*self.vehicles, *self.people)

    def interior(self) -> Any:
        """The room's floor plan (shapely polygon): ``room.outline``, or the size's rectangle."""
        from shapely.geometry import Polygon, box

        if self.outline is None:
            return box(0.0, 0.0, self.size[0], self.size[1])
        poly = Polygon(self.outline)
        return poly if poly.exterior.is_ccw else Polygon(self.outline[::-1])

    def _wall_lines(self) -> list[tuple[str, Point, Point, float, float, str]]:
        """(id, start, end, thickness, height, material) of every wall's centre line, no gaps.

        Outer walls run along the outline's edges, outside the interior; at convex corners they
        are extended by their thickness so the corner is closed.
        """
        t = self.wall_thickness
        pts = list(self.interior().exterior.coords)[:-1]
        n = len(pts)
        dirs = []
        for i in range(n):
            (x0, y0), (x1, y1) = pts[i], pts[(i + 1) % n]
            ln = math.hypot(x1 - x0, y1 - y0)
            dirs.append(((x1 - x0) / ln, (y1 - y0) / ln))
        out: list[tuple[str, Point, Point, float, float, str]] = []
        for i in range(n):
            (ax, ay), (bx, by) = pts[i], pts[(i + 1) % n]
            dx, dy = dirs[i]
            px, py = dirs[i - 1]
            qx, qy = dirs[(i + 1) % n]
            e0 = t if px * dy - py * dx > 1e-9 else 0.0  # convex corner at the start
            e1 = t if dx * qy - dy * qx > 1e-9 else 0.0
            nx, ny = dy, -dx  # outward normal of a counter-clockwise outline
            start = (ax + nx * t / 2 - dx * e0, ay + ny * t / 2 - dy * e0)
            end = (bx + nx * t / 2 + dx * e1, by + ny * t / 2 + dy * e1)
            out.append((f"outer_{i}", start, end, t, self.height, "opaque"))
        for w in self.inner_walls:
            h = self.height if w.height is None else min(w.height, self.height)
            out.append((w.id, w.start, w.end, w.thickness, h, w.material))
        return out

    def door_point(self, d: Door) -> Point:
        """A door's centre on the floor plan (a legacy door: on the interior's boundary)."""
        if d.point is not None:
            return d.point
        sx, sy = self.size
        return {
            "south": (d.at, 0.0),
            "north": (d.at, sy),
            "west": (0.0, d.at),
            "east": (sx, d.at),
        }[d.wall]

    def door_wall(self, d: Door) -> tuple[int, float, float]:
        """(index into the wall lines, distance along that wall's centre line, distance from
        it) of the wall a door is cut in: the one whose centre line passes nearest."""
        px, py = self.door_point(d)
        best = (0, 0.0, math.inf)
        for k, (_, (x0, y0), (x1, y1), _, _, _) in enumerate(self._wall_lines()):
            ln = math.hypot(x1 - x0, y1 - y0)
            ux, uy = (x1 - x0) / ln, (y1 - y0) / ln
            u = min(max((px - x0) * ux + (py - y0) * uy, 0.0), ln)
            dist = math.hypot(x0 + u * ux - px, y0 + u * uy - py)
            if dist < best[2] - 1e-9:
                best = (k, u, dist)
        return best

    def walls(self) -> tuple[Wall, ...]:
        """Wall segments with gaps for the doors, plus lintels: the outer walls (outside the
        interior) and the interior walls."""
        lines = self._wall_lines()
        gaps: dict[int, list[tuple[float, float, float]]] = {}
        for d in self.doors:
            k, u, _ = self.door_wall(d)
            gaps.setdefault(k, []).append((u - d.width / 2, u + d.width / 2, d.height))
        out: list[Wall] = []
        for k, (_, (x0, y0), (x1, y1), t, h, material) in enumerate(lines):
            ln = math.hypot(x1 - x0, y1 - y0)
            ux, uy = (x1 - x0) / ln, (y1 - y0) / ln

            def seg(
                u0: float,
                u1: float,
                z: float,
                height: float,
                x0: float = x0,
                y0: float = y0,
                ux: float = ux,
                uy: float = uy,
                t: float = t,
                material: str = material,
            ) -> Wall:
                a = (x0 + u0 * ux, y0 + u0 * uy)
                b = (x0 + u1 * ux, y0 + u1 * uy)
                return Wall(a, b, t, height, z, material)

            cur = 0.0
            for g0, g1, gh in sorted(gaps.get(k, [])):
                g0, g1 = max(g0, 0.0), min(g1, ln)
                if g0 > cur:
                    out.append(seg(cur, g0, 0.0, h))
                if gh < h and g1 > g0:
                    out.append(seg(g0, g1, gh, h - gh))
                cur = max(cur, g1)
            if cur < ln:
                out.append(seg(cur, ln, 0.0, h))
        return tuple(out)

    def bounds(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """The room with its walls (+ margin), map frame (xmin, ymin, xmax, ymax)."""
        t = self.wall_thickness + margin
        x0, y0, x1, y1 = self.interior().bounds
        return (x0 - t, y0 - t, x1 + t, y1 + t)

    def grid_spec(self, resolution: float = 0.05, margin: float = 0.5) -> GridSpec:
        """A grid covering the room and its walls."""
        return GridSpec.covering(self.bounds(), resolution, margin)

    # -- ground truth -------------------------------------------------------------------------
    def ground_truth(
        self, spec: GridSpec, t: float | None = None, band: tuple[float, float] = BAND
    ) -> GroundTruth:
        """The 2D occupancy of everything in the height band, on ``spec``, at patrol time t.

        A cell is occupied when an obstacle's footprint meets the closed cell (its centre lies
        within half a cell of the footprint, mitred): a cell that only touches an obstacle's edge
        counts, since a sensor hit on that surface lands on either side of the cell boundary.
        """
        from shapely.geometry import box

        objs = self.objects_at(t)
        footprints = {o.id: (o.cls, o.footprint(band)) for o in objs}
        walls = []
        for w in self.walls():
            if w.z > band[1] or w.z + w.height < band[0]:
                continue
            pose, size = w.box()
            walls.append(_rect(pose, size[0], size[1]))
        holes = [h.polygon() for h in self.holes]
        shapes = [p for _, p in footprints.values() if not p.is_empty] + walls + holes
        occ = rasterize(spec, shapes, grow=spec.resolution / 2)
        inside = self.interior()
        region = rasterize(spec, [inside])
        if self.outline is None:
            outer = rasterize(spec, [box(*self.bounds())])
        else:
            outer = rasterize(spec, [inside.buffer(self.wall_thickness, join_style="mitre")])
        data = np.full(spec.shape, -1, dtype=np.int8)
        data[outer | region] = 0
        data[occ & (outer | region)] = 100
        return GroundTruth(spec, data, region, footprints, band)

    def object(self, object_id: str) -> WorldObject:
        """The object ``object_id`` (KeyError when there is none)."""
        for o in self.all_objects():
            if o.id == object_id:
                return o
        raise KeyError(object_id)


def _rect(pose: Pose2, length: float, width: float) -> Any:
    from shapely.geometry import Polygon

    hx, hy = length / 2, width / 2
    corners = pose.apply([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return Polygon(corners)


def _is_axis_box(s: Any) -> bool:
    """Whether a shapely geometry is an axis-aligned rectangle (a polygon filling its bounds)."""
    if s.geom_type != "Polygon" or len(s.interiors) > 0:
        return False
    x0, y0, x1, y1 = s.bounds
    area = (x1 - x0) * (y1 - y0)
    return area > 0 and abs(float(s.area) - area) <= 1e-9 * area


def rasterize(spec: GridSpec, shapes: Iterable[Any], grow: float = 0.0) -> npt.NDArray[np.bool_]:
    """Cells whose centres lie inside any of the shapely polygons (optionally grown), ``[iy, ix]``.

    Exact and vectorised (``shapely.contains_xy`` on the cell centres of each shape's window);
    a centre exactly on an edge counts as inside.
    """
    import shapely

    mask = np.zeros(spec.shape, dtype=bool)
    for shp in shapes:
        s = shp.buffer(grow, join_style="mitre") if grow > 0 else shp
        if s.is_empty:
            continue
        win = spec.window(tuple(s.bounds))  # type: ignore[arg-type]
        if win.empty:
            continue
        if spec.origin[2] == 0.0 and _is_axis_box(s):
            # the room, its walls, unrotated boxes: a centre is inside when each coordinate is
            # (the same centres as below, one row and one column of them)
            x0, y0, x1, y1 = s.bounds
            cols, rows = np.arange(win.ix0, win.ix1), np.arange(win.iy0, win.iy1)
            xs = spec.cell_to_world(np.column_stack([cols, np.full_like(cols, win.iy0)]))[:, 0]
            ys = spec.cell_to_world(np.column_stack([np.full_like(rows, win.ix0), rows]))[:, 1]
            in_x = (xs >= x0) & (xs <= x1)
            in_y = (ys >= y0) & (ys <= y1)
            mask[win.slices] |= in_y[:, None] & in_x[None, :]
            continue
        ix, iy = np.meshgrid(np.arange(win.ix0, win.ix1), np.arange(win.iy0, win.iy1))
        c = spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
        shapely.prepare(s)
        inside = shapely.intersects_xy(s, c[:, 0], c[:, 1]).reshape(ix.shape)
        mask[win.slices] |= inside
    return mask


# ----------------------------------------------------------------------------------------------
# Loading and validation


class _Map(dict):  # type: ignore[type-arg]
    """A YAML mapping that remembers the line of each key (1-based)."""

    lines: dict[Any, int]
    line: int


_Loader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # the C parser when built


class _LineLoader(_Loader):  # type: ignore[misc,valid-type]
    pass


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> _Map:
    loader.flatten_mapping(node)
    out = _Map()
    out.lines = {}
    out.line = node.start_mark.line + 1
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)  # type: ignore[no-untyped-call]
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"a key must be a name, not a {type(key).__name__} (a missing 'key:' before a "
                "value?)",
                key_node.start_mark,
            ) from None
        out[key] = loader.construct_object(value_node, deep=True)  # type: ignore[no-untyped-call]
        out.lines[key] = key_node.start_mark.line + 1
    return out


_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


class _Ctx:
    """Where in the file a value came from, for error messages."""

    def __init__(self, file: str) -> None:
        self.file = file

    def fail(self, node: Any, key: str | int | None, path: str, msg: str, value: Any) -> InputError:
        line = None
        if isinstance(node, _Map):
            line = node.lines.get(key, node.line) if key is not None else node.line
        where = f"{self.file}: line {line}: " if line else f"{self.file}: "
        shown = repr(value)
        if len(shown) > 120:
            shown = shown[:100] + "..." + shown[-10:]
        return InputError(f"{where}{path}: {msg}, got {shown}")


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _mapping(ctx: _Ctx, node: Any, path: str, known: Iterable[str] | None = None) -> _Map:
    """``node`` as a mapping whose keys are all in ``known`` (None: any keys)."""
    if not isinstance(node, dict):
        raise ctx.fail(None, None, path or "the file", "expected a mapping of keys", node)
    if known is not None:
        names = set(known)
        for k in node:
            if k not in names:
                raise ctx.fail(
                    node,
                    k,
                    _join(path, str(k)),
                    f"unknown key (known: {', '.join(sorted(names))})",
                    k,
                )
    return node  # type: ignore[return-value]


def _get(
    ctx: _Ctx,
    node: Any,
    key: str,
    path: str,
    default: Any = ...,
) -> Any:
    if not isinstance(node, dict):
        raise ctx.fail(None, None, path or "the file", "expected a mapping of keys", node)
    if key not in node:
        if default is ...:
            raise ctx.fail(node, None, _join(path, key), "missing key", None)
        return default
    return node[key]


def _is_finite_number(v: Any) -> bool:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        return False


def _number(
    ctx: _Ctx,
    node: Any,
    key: str,
    path: str,
    default: Any = ...,
    *,
    positive: bool = False,
    nonneg: bool = False,
    maximum: float | None = None,
) -> float:
    v = _get(ctx, node, key, path, default)
    p = _join(path, key)
    if not _is_finite_number(v):
        raise ctx.fail(node, key, p, "expected a finite number", v)
    if positive and v <= 0:
        raise ctx.fail(node, key, p, "must be > 0", v)
    if nonneg and v < 0:
        raise ctx.fail(node, key, p, "must be >= 0", v)
    lim = limits.current().max_coordinate_m if maximum is None else maximum
    if abs(v) > lim:
        bound = f"at most {lim:g}" if positive or nonneg else f"within +-{lim:g}"
        raise ctx.fail(node, key, p, f"must be {bound}", v)
    return float(v)


def _vector(
    ctx: _Ctx, node: Any, key: str, path: str, n: int, default: Any = ..., *, positive: bool = False
) -> tuple[float, ...]:
    v = _get(ctx, node, key, path, default)
    p = _join(path, key)
    ok = isinstance(v, list | tuple) and len(v) == n and all(_is_finite_number(x) for x in v)
    if not ok:
        raise ctx.fail(node, key, p, f"expected a list of {n} finite numbers", v)
    if positive and any(x <= 0 for x in v):
        raise ctx.fail(node, key, p, "every value must be > 0", v)
    lim = limits.current().max_coordinate_m
    if any(abs(x) > lim for x in v):
        raise ctx.fail(node, key, p, f"every value must be within +-{lim:g}", v)
    return tuple(float(x) for x in v)


def _points(
    ctx: _Ctx, node: Any, key: str, path: str, min_len: int = 1, default: Any = ...
) -> tuple[Point, ...]:
    v = _get(ctx, node, key, path, default)
    p = _join(path, key)
    if not isinstance(v, list) or len(v) < min_len:
        raise ctx.fail(node, key, p, f"expected a list of at least {min_len} [x, y] points", v)
    cap = limits.current().max_world_points
    if len(v) > cap:
        raise ctx.fail(
            node, key, p, f"more than {cap:,} points (max_world_points)", f"{len(v):,} points"
        )
    lim = limits.current().max_coordinate_m
    out: list[Point] = []
    for i, q in enumerate(v):
        ok = (
            isinstance(q, list | tuple)
            and len(q) == 2
            and all(_is_finite_number(x) and abs(x) <= lim for x in q)
        )
        if not ok:
            raise ctx.fail(node, key, f"{p}[{i}]", "expected [x, y] finite numbers", q)
        out.append((float(q[0]), float(q[1])))
    return tuple(out)


def _string(
    ctx: _Ctx,
    node: Any,
    key: str,
    path: str,
    default: Any = ...,
    choices: Sequence[str] | None = None,
) -> str:
    v = _get(ctx, node, key, path, default)
    p = _join(path, key)
    if not isinstance(v, str) or not v:
        raise ctx.fail(node, key, p, "expected a non-empty string", v)
    if choices is not None and v not in choices:
        raise ctx.fail(node, key, p, f"must be one of {', '.join(choices)}", v)
    return v


def _items(ctx: _Ctx, doc: Any, key: str) -> list[Any]:
    """A top-level list section (``objects``, ``people``...): absent or null is empty."""
    v = _get(ctx, doc, key, "", None)
    if v is None:
        return []
    if not isinstance(v, list):
        raise ctx.fail(doc, key, key, "expected a list", v)
    cap = limits.current().max_world_objects
    if len(v) > cap:
        raise ctx.fail(
            doc, key, key, f"more than {cap:,} entries (max_world_objects)", f"{len(v):,}"
        )
    return v


# -- one validator per section --------------------------------------------------------------------
# Each section of a world file is read by one function below, which names its known keys; a new
# key is one entry in its set and one read in its function, a new section one function and one
# entry in TOP_KEYS (and a field of World).

TOP_KEYS = (
    "format",
    "name",
    "room",
    "walls",
    "holes",
    "objects",
    "people",
    "vehicles",
    "changes",
    "robot",
    "hmd",
    "edits",
    "run",
)
ROOM_KEYS = ("size", "outline", "height", "wall_thickness", "doors")
DOOR_KEYS = ("wall", "at", "width", "height")
WALL_KEYS = ("id", "from", "to", "thickness", "height", "material")
HOLE_KEYS = ("id", "outline", "depth")
OBJECT_KEYS = (
    "id",
    "class",
    "shape",
    "pose",
    "size",
    "leg",
    "z",
    "material",
    "file",
    "scale",
    "levels",
)
PERSON_KEYS = ("id", "path", "speed", "start", "mode", "radius", "height")
VEHICLE_KEYS = ("id", "class", "path", "speed", "start", "mode", "size")
RUN_KEYS = (
    "mapping_time",
    "explore_speed",
    "patrol_speed",
    "trial_timeout",
    "trials",
    "robot_height",
    "camera_mount",
    "camera_pitch_deg",
    "lidar_height",
)
CHANGE_KEYS = ("time", "action", "object", "pose")
ROBOT_KEYS = ("start", "radius", "explore", "patrol")
HMD_KEYS = ("path", "speed", "start")
MIN_ROOM_SIDE_M = 0.5  # a smaller room holds no robot
MAX_SIZE_M = 1000.0  # sizes, heights and thicknesses of anything in a world
MAX_TIME_S = 1e7  # times in a world (s): about 116 days of simulation
MAX_SPEED_M_S = 1000.0


@dataclass(frozen=True, slots=True)
class _Room:
    size: tuple[float, float]
    height: float
    wall_thickness: float
    doors: tuple[Door, ...]
    outline: tuple[Point, ...] | None
    node: Any  # the room section as read (for error lines)


def _parse_room(ctx: _Ctx, doc: Any) -> _Room:
    room = _mapping(ctx, _get(ctx, doc, "room", ""), "room", ROOM_KEYS)
    outline = _outline(ctx, room)
    if outline is not None and "size" not in room:
        sx = max(x for x, _ in outline)
        sy = max(y for _, y in outline)
    else:
        sx, sy = _vector(ctx, room, "size", "room", 2, positive=True)
    if min(sx, sy) < MIN_ROOM_SIDE_M:
        raise ctx.fail(
            room, "size", "room.size", f"each side must be >= {MIN_ROOM_SIDE_M} m", [sx, sy]
        )
    height = _number(ctx, room, "height", "room", 2.8, positive=True, maximum=MAX_SIZE_M)
    wall_t = _number(ctx, room, "wall_thickness", "room", 0.15, positive=True, maximum=MAX_SIZE_M)
    if outline is not None:
        for j, (x, y) in enumerate(outline):
            if not (-1e-9 <= x <= sx + 1e-9 and -1e-9 <= y <= sy + 1e-9):
                raise ctx.fail(
                    room, "outline", f"room.outline[{j}]", f"outside [0, {sx}] x [0, {sy}]", [x, y]
                )
    # the simulator rasterises the whole room (walls and margin included) at 5 cm and finer
    _check_world_grid(ctx, room, sx, sy, wall_t)
    doors: list[Door] = []
    raw = _get(ctx, room, "doors", "room", None) or []
    if not isinstance(raw, list):
        raise ctx.fail(room, "doors", "room.doors", "expected a list of doors", raw)
    for i, d in enumerate(raw):
        p = f"room.doors[{i}]"
        d = _mapping(ctx, d, p, DOOR_KEYS)
        width = _number(ctx, d, "width", p, 0.9, positive=True, maximum=MAX_SIZE_M)
        dh = _number(ctx, d, "height", p, min(2.1, height), positive=True, maximum=MAX_SIZE_M)
        if isinstance(_get(ctx, d, "at", p), list):
            px, py = _vector(ctx, d, "at", p, 2)
            doors.append(Door("point", 0.0, width, dh, (px, py)))
            continue
        if outline is not None:
            raise ctx.fail(
                d, "at", f"{p}.at", "with room.outline, a door is a point: at: [x, y]", d.get("at")
            )
        wall = _string(ctx, d, "wall", p, choices=WALLS)
        at = _number(ctx, d, "at", p)
        extent = sx if wall in ("south", "north") else sy
        if at - width / 2 < 0 or at + width / 2 > extent:
            raise ctx.fail(
                d, "at", f"{p}.at", f"door does not fit in the {wall} wall (0..{extent})", at
            )
        doors.append(Door(wall, at, width, dh))
    return _Room((sx, sy), height, wall_t, tuple(doors), outline, room)


WORLD_GRID_RESOLUTION = 0.05  # the finest grid the simulator lays over a world (m)


def _check_world_grid(ctx: _Ctx, room: Any, sx: float, sy: float, wall_t: float) -> None:
    pad = 2 * (wall_t + 0.5)
    w = (sx + pad) / WORLD_GRID_RESOLUTION
    h = (sy + pad) / WORLD_GRID_RESOLUTION
    cap = limits.current().max_world_cells
    if w * h > cap:
        raise ctx.fail(
            room,
            "size",
            "room",
            f"a world of {sx:g} x {sy:g} m with {wall_t:g} m walls needs {w * h:,.0f} cells at "
            f"{WORLD_GRID_RESOLUTION} m, more than the limit of {cap:,} (max_world_cells; "
            f"{limits.how_to_raise('max_world_cells')})",
            [sx, sy],
        )


def _parse_object(ctx: _Ctx, node: Any, path: str, base: Path | None) -> WorldObject:
    node = _mapping(ctx, node, path, OBJECT_KEYS)
    oid = _string(ctx, node, "id", path)
    cls = _string(ctx, node, "class", path)
    shape = _string(ctx, node, "shape", path, choices=SHAPES)
    x, y, yaw = _vector(ctx, node, "pose", path, 3)
    material = _string(ctx, node, "material", path, "opaque", MATERIALS)
    z = _number(ctx, node, "z", path, 0.0, nonneg=True, maximum=MAX_SIZE_M)
    leg_default = {"chair": 0.03, "shelf": 0.08}.get(shape, 0.05)
    leg = _number(ctx, node, "leg", path, leg_default, positive=True, maximum=MAX_SIZE_M)
    verts = faces = None
    if shape == "mesh":
        fname = _string(ctx, node, "file", path)
        scale = _number(ctx, node, "scale", path, 1.0, positive=True, maximum=1e6)
        fpath = Path(fname) if base is None or Path(fname).is_absolute() else base / fname
        verts, faces = _load_mesh(ctx, node, f"{path}.file", fpath)
        verts = verts * scale
        verts[:, 2] -= verts[:, 2].min()
        ext = verts.max(axis=0) - verts.min(axis=0)
        if not (np.isfinite(ext).all() and float(ext.max()) <= MAX_SIZE_M):
            raise ctx.fail(
                node,
                "scale",
                f"{path}.scale",
                f"the scaled mesh is larger than {MAX_SIZE_M:g} m",
                scale,
            )
        if float(ext[2]) <= 0.0:
            raise ctx.fail(node, "file", f"{path}.file", "the mesh is flat (no height)", str(fpath))
        size = (float(ext[0]), float(ext[1]), float(ext[2]))
    else:
        size = _vector(ctx, node, "size", path, 3, positive=True)  # type: ignore[assignment]
        if max(size) > MAX_SIZE_M:
            raise ctx.fail(node, "size", f"{path}.size", f"must be within {MAX_SIZE_M:g} m", size)
        if shape in ("table", "chair", "shelf") and 2 * leg >= min(size[0], size[1]):
            raise ctx.fail(node, "leg", f"{path}.leg", "legs wider than the object", leg)
    levels: tuple[float, ...] = ()
    if "levels" in node:
        raw = node["levels"]
        ok = (
            shape == "shelf"
            and isinstance(raw, list)
            and len(raw) > 0
            and all(
                not isinstance(v, bool) and isinstance(v, int | float) and 0 < v <= size[2]
                for v in raw
            )
        )
        if not ok:
            raise ctx.fail(
                node,
                "levels",
                f"{path}.levels",
                "a shelf's board heights: a list of numbers in (0, height]",
                raw,
            )
        levels = tuple(sorted(float(v) for v in raw))
    return WorldObject(
        oid, cls, shape, Pose2(x, y, yaw), size, material, z, leg, verts, faces, levels
    )


def _load_mesh(
    ctx: _Ctx, node: Any, path: str, fpath: Path
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    from augmap.hmd.mesh import load_mesh

    if not fpath.is_file():
        raise ctx.fail(node, "file", path, "mesh file not found", str(fpath))
    try:
        m = load_mesh(fpath)  # the mesh reader's checks and limits; z is up
    except InputError as e:
        raise ctx.fail(node, "file", path, f"cannot use the mesh ({e})", str(fpath)) from None
    v = np.asarray(m.vertices, dtype=np.float64)
    v = v.copy()
    v[:, :2] -= (v[:, :2].min(axis=0) + v[:, :2].max(axis=0)) / 2
    return v, np.asarray(m.faces, dtype=np.int64)


def _parse_objects(ctx: _Ctx, doc: Any, base: Path | None, ids: set[str]) -> list[WorldObject]:
    objects: list[WorldObject] = []
    for i, o in enumerate(_items(ctx, doc, "objects")):
        obj = _parse_object(ctx, o, f"objects[{i}]", base)
        if obj.id in ids:
            raise ctx.fail(o, "id", f"objects[{i}].id", "duplicate object id", obj.id)
        ids.add(obj.id)
        objects.append(obj)
    return objects


def _parse_people(ctx: _Ctx, doc: Any, ids: set[str], agent_ids: set[str]) -> list[Person]:
    people: list[Person] = []
    for i, q in enumerate(_items(ctx, doc, "people")):
        p = f"people[{i}]"
        q = _mapping(ctx, q, p, PERSON_KEYS)
        person = Person(
            _string(ctx, q, "id", p),
            _points(ctx, q, "path", p, 2),
            _number(ctx, q, "speed", p, 1.2, positive=True, maximum=MAX_SPEED_M_S),
            _number(ctx, q, "start", p, 0.0, nonneg=True, maximum=MAX_TIME_S),
            _string(ctx, q, "mode", p, "pingpong", PERSON_MODES),
            _number(ctx, q, "radius", p, 0.22, positive=True, maximum=MAX_SIZE_M),
            _number(ctx, q, "height", p, 1.7, positive=True, maximum=MAX_SIZE_M),
        )
        if person.id in agent_ids or person.id in ids:
            raise ctx.fail(q, "id", f"{p}.id", "duplicate id", person.id)
        agent_ids.add(person.id)
        people.append(person)
    return people


def _parse_vehicles(ctx: _Ctx, doc: Any, ids: set[str], agent_ids: set[str]) -> list[Vehicle]:
    vehicles: list[Vehicle] = []
    for i, q in enumerate(_items(ctx, doc, "vehicles")):
        p = f"vehicles[{i}]"
        q = _mapping(ctx, q, p, VEHICLE_KEYS)
        size = _vector(ctx, q, "size", p, 3, [2.2, 1.1, 2.1], positive=True)
        if max(size) > MAX_SIZE_M:
            raise ctx.fail(q, "size", f"{p}.size", f"must be within {MAX_SIZE_M:g} m", size)
        vehicle = Vehicle.make(
            _string(ctx, q, "id", p),
            _points(ctx, q, "path", p, 2),
            (size[0], size[1], size[2]),
            _number(ctx, q, "speed", p, 1.5, positive=True, maximum=MAX_SPEED_M_S),
            _number(ctx, q, "start", p, 0.0, nonneg=True, maximum=MAX_TIME_S),
            _string(ctx, q, "mode", p, "pingpong", PERSON_MODES),
            _string(ctx, q, "class", p, "vehicle"),
        )
        if vehicle.id in agent_ids or vehicle.id in ids:
            raise ctx.fail(q, "id", f"{p}.id", "duplicate id", vehicle.id)
        agent_ids.add(vehicle.id)
        vehicles.append(vehicle)
    return vehicles


def _parse_changes(ctx: _Ctx, doc: Any, base: Path | None, ids: set[str]) -> list[Change]:
    changes: list[Change] = []
    for i, c in enumerate(_items(ctx, doc, "changes")):
        p = f"changes[{i}]"
        c = _mapping(ctx, c, p, CHANGE_KEYS)
        t = _number(ctx, c, "time", p, nonneg=True, maximum=MAX_TIME_S)
        action = _string(ctx, c, "action", p, choices=ACTIONS)
        if action == "add":
            obj = _parse_object(ctx, _get(ctx, c, "object", p), f"{p}.object", base)
            if obj.id in ids:
                raise ctx.fail(c, "object", f"{p}.object.id", "duplicate object id", obj.id)
            ids.add(obj.id)
            changes.append(Change(t, action, obj.id, obj=obj))
        else:
            oid = _get(ctx, c, "object", p)
            if not isinstance(oid, str) or not oid:
                raise ctx.fail(c, "object", f"{p}.object", "expected an object id", oid)
            if oid not in ids:
                raise ctx.fail(c, "object", f"{p}.object", "no object with this id", oid)
            pose = None
            if action == "move":
                pose = Pose2(*_vector(ctx, c, "pose", p, 3))
            changes.append(Change(t, action, oid, pose=pose))
    return changes


def _parse_robot(ctx: _Ctx, doc: Any) -> RobotSetup:
    node = _get(ctx, doc, "robot", "", None)
    if node is None:
        return RobotSetup(Pose2(0.5, 0.5, 0.0), 0.2, (), ())
    node = _mapping(ctx, node, "robot", ROBOT_KEYS)
    return RobotSetup(
        Pose2(*_vector(ctx, node, "start", "robot", 3)),
        _number(ctx, node, "radius", "robot", 0.2, positive=True, maximum=MAX_SIZE_M),
        _points(ctx, node, "explore", "robot", 1, []) if "explore" in node else (),
        _points(ctx, node, "patrol", "robot", 2) if "patrol" in node else (),
    )


def _parse_hmd(ctx: _Ctx, doc: Any) -> WearerSetup:
    node = _get(ctx, doc, "hmd", "", None)
    if node is None:
        return WearerSetup(())
    node = _mapping(ctx, node, "hmd", HMD_KEYS)
    return WearerSetup(
        _points(ctx, node, "path", "hmd", 1),
        _number(ctx, node, "speed", "hmd", 0.7, positive=True, maximum=MAX_SPEED_M_S),
        _number(ctx, node, "start", "hmd", 0.0, nonneg=True, maximum=MAX_TIME_S),
    )


def _parse_edits(ctx: _Ctx, doc: Any) -> list[dict[str, Any]]:
    """Scripted edits: ``time`` plus one edit in the ``augmap merge --edits`` form, validated by
    the edit reader itself."""
    from augmap.edits.ops import parse_edit

    edits: list[dict[str, Any]] = []
    for i, e in enumerate(_items(ctx, doc, "edits")):
        p = f"edits[{i}]"
        e = _mapping(ctx, e, p)
        _number(ctx, e, "time", p, 0.0, nonneg=True, maximum=MAX_TIME_S)
        plain = _plain(e)
        body = {k: v for k, v in plain.items() if k != "time"}
        try:
            parse_edit(body, i)
        except InputError as err:
            raise ctx.fail(e, None, p, f"not a valid edit ({err})", body) from None
        edits.append(plain)
    return edits


def parse_world(doc: Any, source: str | Path = "<world>") -> World:
    """Build a :class:`World` from a parsed YAML document, validating every field."""
    src_path = Path(source) if not str(source).startswith("<") else None
    ctx = _Ctx(str(source))
    base = src_path.parent if src_path is not None else None
    if not isinstance(doc, dict):
        raise InputError(f"{source}: expected a YAML mapping at the top, got {type(doc).__name__}")
    _mapping(ctx, doc, "", TOP_KEYS)
    fmt = _get(ctx, doc, "format", "", 1)
    if fmt != 1 or isinstance(fmt, bool):
        raise ctx.fail(
            doc, "format", "format", "unsupported world format (this reader knows 1)", fmt
        )
    name = _string(ctx, doc, "name", "", src_path.stem if src_path else "world")
    room = _parse_room(ctx, doc)
    outline = room.outline
    inner = _inner_walls(ctx, doc, room.height)
    ids: set[str] = set()
    objects = _parse_objects(ctx, doc, base, ids)
    agent_ids: set[str] = set()
    people = _parse_people(ctx, doc, ids, agent_ids)
    vehicles = _parse_vehicles(ctx, doc, ids, agent_ids)
    holes = _holes(ctx, doc)
    changes = _parse_changes(ctx, doc, base, ids)
    robot = _parse_robot(ctx, doc)
    hmd = _parse_hmd(ctx, doc)
    edits = _parse_edits(ctx, doc)
    world = World(
        name,
        room.size,
        room.height,
        room.wall_thickness,
        room.doors,
        tuple(objects),
        tuple(people),
        tuple(changes),
        robot,
        hmd,
        tuple(edits),
        src_path,
        outline,
        inner,
        holes,
        tuple(vehicles),
        _run(ctx, doc),
    )
    _check_inside(ctx, doc, world)
    _check_doors(ctx, room, world)
    _check_raster_work(ctx, doc, world)
    return world


def _outline(ctx: _Ctx, room: Any) -> tuple[Point, ...] | None:
    """``room.outline``: a simple polygon of at least 3 corners (m), or None."""
    from shapely.geometry import Polygon

    if not isinstance(room, dict) or "outline" not in room:
        return None
    pts = _points(ctx, room, "outline", "room", 3)
    poly = Polygon(pts)
    if not poly.is_valid or poly.area <= 0:
        raise ctx.fail(
            room,
            "outline",
            "room.outline",
            "not a simple polygon with an area",
            [list(q) for q in pts],
        )
    return pts


def _inner_walls(ctx: _Ctx, doc: Any, height: float) -> tuple[InnerWall, ...]:
    raw = _items(ctx, doc, "walls")
    out: list[InnerWall] = []
    ids: set[str] = set()
    for i, w in enumerate(raw):
        p = f"walls[{i}]"
        w = _mapping(ctx, w, p, WALL_KEYS)
        wid = _string(ctx, w, "id", p, f"wall_{i}")
        if wid in ids:
            raise ctx.fail(w, "id", f"{p}.id", "duplicate wall id", wid)
        ids.add(wid)
        a = _vector(ctx, w, "from", p, 2)
        b = _vector(ctx, w, "to", p, 2)
        if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-3:
            raise ctx.fail(w, "to", f"{p}.to", "a wall needs a length", list(b))
        wh = (
            _number(ctx, w, "height", p, height, positive=True, maximum=MAX_SIZE_M)
            if "height" in w
            else None
        )
        out.append(
            InnerWall(
                wid,
                (a[0], a[1]),
                (b[0], b[1]),
                _number(ctx, w, "thickness", p, 0.12, positive=True, maximum=MAX_SIZE_M),
                wh,
                _string(ctx, w, "material", p, "opaque", MATERIALS),
            )
        )
    return tuple(out)


def _holes(ctx: _Ctx, doc: Any) -> tuple[Hole, ...]:
    from shapely.geometry import Polygon

    raw = _items(ctx, doc, "holes")
    out: list[Hole] = []
    for i, h in enumerate(raw):
        p = f"holes[{i}]"
        h = _mapping(ctx, h, p, HOLE_KEYS)
        pts = _points(ctx, h, "outline", p, 3)
        poly = Polygon(pts)
        if not poly.is_valid or poly.area <= 0:
            raise ctx.fail(h, "outline", f"{p}.outline", "not a simple polygon with an area", pts)
        out.append(
            Hole(
                _string(ctx, h, "id", p, f"hole_{i}"),
                pts,
                _number(ctx, h, "depth", p, 0.5, positive=True, maximum=MAX_SIZE_M),
            )
        )
    return tuple(out)


def _run(ctx: _Ctx, doc: Any) -> RunSettings:
    node = _get(ctx, doc, "run", "", None)
    if node is None:
        return RunSettings()
    node = _mapping(ctx, node, "run", RUN_KEYS)

    def num(key: str) -> float | None:
        return _number(ctx, node, key, "run", positive=True) if key in node else None

    trials = None
    if "trials" in node:
        v = node["trials"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ctx.fail(node, "trials", "run.trials", "expected an integer >= 0", v)
        trials = int(v)
    mount = None
    if "camera_mount" in node:
        mx, my, mz = _vector(ctx, node, "camera_mount", "run", 3)
        if mz <= 0:
            raise ctx.fail(node, "camera_mount", "run.camera_mount", "z must be > 0", [mx, my, mz])
        mount = (mx, my, mz)
    pitch = None
    if "camera_pitch_deg" in node:
        pitch = _number(ctx, node, "camera_pitch_deg", "run")
        if not -90.0 < pitch < 90.0:
            raise ctx.fail(
                node, "camera_pitch_deg", "run.camera_pitch_deg", "must be in (-90, 90)", pitch
            )
    return RunSettings(
        num("mapping_time"),
        num("explore_speed"),
        num("patrol_speed"),
        num("trial_timeout"),
        trials,
        num("robot_height"),
        mount,
        pitch,
        num("lidar_height"),
    )


def _check_doors(ctx: _Ctx, room: _Room, w: World) -> None:
    """A door must lie on a wall and fit in it."""
    for i, d in enumerate(w.doors):
        if d.point is None:
            continue
        k, u, dist = w.door_wall(d)
        _, (x0, y0), (x1, y1), t, _, _ = w._wall_lines()[k]
        ln = math.hypot(x1 - x0, y1 - y0)
        p = f"room.doors[{i}].at"
        node = room.node["doors"][i]
        if dist > t / 2 + 0.02:
            raise ctx.fail(
                node, "at", p, f"not on a wall (nearest {dist - t / 2:.2f} m away)", list(d.point)
            )
        if u - d.width / 2 < -1e-6 or u + d.width / 2 > ln + 1e-6:
            raise ctx.fail(node, "at", p, "the door does not fit in its wall", list(d.point))


_PLAIN_BUDGET = 1_000_000  # values copied out of one section (YAML aliases can nest exponentially)


def _plain(v: Any, budget: list[int] | None = None) -> Any:
    budget = [_PLAIN_BUDGET] if budget is None else budget
    budget[0] -= 1
    if budget[0] < 0:
        raise InputError("a world file section expands to more than a million values")
    if isinstance(v, dict):
        return {k: _plain(x, budget) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain(x, budget) for x in v]
    return v


def _check_raster_work(ctx: _Ctx, doc: Any, w: World) -> None:
    """Refuse objects whose footprints together cover many times the world's grid.

    The ground truth tests every cell centre of each object's bounding window (rotated and mesh
    footprints; the room, walls and unrotated boxes take one row and one column), so its cost is
    the sum of those windows: bounded here, before any of it runs, by four times the
    ``max_world_cells`` limit.
    """
    res = WORLD_GRID_RESOLUTION
    sx, sy = w.size
    pad = 2 * (w.wall_thickness + 0.5)
    gw, gh = (sx + pad) / res, (sy + pad) / res
    total = 0.0
    for o in w.all_objects():
        side = math.hypot(o.size[0], o.size[1]) / res + 2  # the window of any rotation
        total += min(gw, side) * min(gh, side)
    cap = 4 * limits.current().max_world_cells
    if total > cap:
        n = len(w.all_objects())
        raise ctx.fail(
            doc,
            "objects",
            "objects",
            f"{n:,} objects whose footprints cover {total:,.0f} grid cells at {res} m together, "
            f"more than 4 x the limit of {limits.current().max_world_cells:,} (max_world_cells; "
            f"{limits.how_to_raise('max_world_cells')})",
            n,
        )


def _check_inside(ctx: _Ctx, doc: Any, w: World) -> None:
    """Objects, routes and paths must lie inside the room."""
    sx, sy = w.size
    import shapely

    interior = w.interior().buffer(1e-6)
    shapely.prepare(interior)

    def inside(x: float, y: float) -> bool:
        return bool(shapely.intersects_xy(interior, x, y))

    for i, o in enumerate(w.objects):
        if not inside(o.pose.x, o.pose.y):
            node = doc["objects"][i]
            raise ctx.fail(
                node,
                "pose",
                f"objects[{i}].pose",
                f"outside the room [0, {sx}] x [0, {sy}]",
                [o.pose.x, o.pose.y, o.pose.yaw],
            )
    robot_node = doc.get("robot")
    if not inside(w.robot.start.x, w.robot.start.y):
        default = " (the default start; give robot.start)" if robot_node is None else ""
        raise ctx.fail(
            robot_node if robot_node is not None else doc,
            "start" if robot_node is not None else None,
            "robot.start",
            f"outside the room [0, {sx}] x [0, {sy}]{default}",
            [w.robot.start.x, w.robot.start.y],
        )
    for key, pts in (("explore", w.robot.explore), ("patrol", w.robot.patrol)):
        for j, (x, y) in enumerate(pts):
            if not inside(x, y):
                raise ctx.fail(robot_node, key, f"robot.{key}[{j}]", "outside the room", [x, y])


def load_world(path: str | Path) -> World:
    """Read and validate a world file (see the module docstring for the format)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: world file not found")
    try:
        size = p.stat().st_size
        if size > limits.current().max_yaml_bytes:
            raise limits.refuse(f"{p}: world file", size, "max_yaml_bytes", "bytes")
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(f"{p}: cannot read world file ({e.strerror})") from e
    from augmap.streams import decode_text

    text = decode_text(p, raw, "a world file (YAML)")
    try:
        doc = yaml.load(text, Loader=_LineLoader)  # a SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e)
        raise InputError(f"{p}: {where}invalid YAML ({' '.join(str(problem).split())})") from e
    except RecursionError:
        raise InputError(f"{p}: invalid YAML (nested too deeply)") from None
    if doc is None:
        raise InputError(f"{p}: the world file is empty (see augmap demo --help for the format)")
    return parse_world(doc, p)
