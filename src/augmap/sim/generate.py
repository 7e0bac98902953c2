"""Generated worlds: offices, warehouses, classrooms and corridors in the world-file format.

(Over 800 lines on purpose: the four kinds of building share the room, door, furniture,
people and route builders, and each kind is a short recipe over them.)

``augmap world generate --kind office --seed 3 --out office3.yaml`` writes a world that
:func:`augmap.sim.world.load_world` reads (format in ``docs/world-format.md``). Every kind draws
its layout from the seed: rooms off a corridor with doorways 0.8-1.2 m wide, glass, furniture
above the LiDAR's scan plane (desk and table tops, rack beams) and below it (low boxes, empty
pallets), hanging obstacles inside the robot's height band, holes in the floor where the kind
has them (warehouse pits), pedestrians whose routes cross each other and the patrol, vehicles
(warehouse forklifts, a corridor's cleaning cart), scripted changes during the patrol (a moved
object, a left-behind one in the robot's way, a removed one), the wearer's edits (the glass and
the holes drawn by hand) and the robot's routes: an exploration route through every room and a
patrol loop that visits every room.

Routes are planned on the world's own ground truth (A* on its clearance), so every route is
drivable by the robot and walkable by the people; a layout whose rooms cannot all be reached is
drawn again. The same kind and seed always give the same file.

Kinds and what they hold:

- ``office``: an L-shaped floor, an L-shaped corridor along the inner corner, two to five rooms
  (offices, a meeting room behind a glass wall), desks and chairs, cabinets, a wall shelf at
  1.0 m (hanging), a low box, bins, three pedestrians.
- ``warehouse``: 26-34 m x 17-22 m, pallet racks in rows (first beam at 0.9-1.2 m, some bays
  holding pallets), a staging area with loaded and empty pallets, hanging ducts, a dock pit,
  three to five pedestrians and one or two forklifts.
- ``classroom``: rows of tables with chairs, a teacher's desk, a glass office in a corner, a
  cabinet, a bin, a low box, two or three students.
- ``corridor``: a long corridor with rooms on both sides, benches, a fire extinguisher, a
  wall-mounted cabinet, a glazed room, three or four pedestrians and sometimes a cleaning cart.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from augmap.errors import InputError

KINDS: tuple[str, ...] = ("office", "warehouse", "classroom", "corridor")
Point = tuple[float, float]
Box = tuple[float, float, float, float]

ROBOT_RADIUS = 0.2
#: clearance (m) a route of the robot keeps from everything in the height band
ROBOT_CLEAR = 0.42
#: clearance a robot's route keeps at least (doorways of 0.8 m leave 0.4 m)
ROUTE_CLEAR = 0.3
#: clearance a walker's route keeps
PERSON_CLEAR = 0.3


def _r(v: float) -> float:
    return round(float(v), 3)


@dataclass
class Room:
    """A place the patrol visits: a room, a corridor, an aisle (axis-aligned box, m)."""

    name: str
    box: Box
    kind: str = "room"

    @property
    def centre(self) -> Point:
        """Centre of the box (m)."""
        x0, y0, x1, y1 = self.box
        return (x0 + x1) / 2, (y0 + y1) / 2


@dataclass
class _Builder:
    kind: str
    seed: int
    rng: np.random.Generator
    name: str
    size: tuple[float, float] = (10.0, 8.0)
    height: float = 2.8
    outline: list[Point] | None = None
    walls: list[dict[str, Any]] = field(default_factory=list)
    doors: list[dict[str, Any]] = field(default_factory=list)
    rooms: list[Room] = field(default_factory=list)
    objects: list[dict[str, Any]] = field(default_factory=list)
    holes: list[dict[str, Any]] = field(default_factory=list)
    keep_free: list[Any] = field(default_factory=list)
    taken: list[Any] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    glass_lines: list[tuple[Point, Point]] = field(default_factory=list)
    failure: str = ""

    # -- layout helpers -----------------------------------------------------------------------
    def uniform(self, a: float, b: float) -> float:
        return float(self.rng.uniform(a, b))

    def next_id(self, cls: str) -> str:
        self.counters[cls] = self.counters.get(cls, 0) + 1
        return f"{cls}_{self.counters[cls]}"

    def interior(self) -> Any:
        from shapely.geometry import Polygon, box

        if self.outline is None:
            return box(0, 0, *self.size)
        return Polygon(self.outline)

    def wall(self, a: Point, b: Point, thickness: float = 0.12, material: str = "opaque") -> None:
        from shapely.geometry import LineString

        w: dict[str, Any] = {
            "id": f"wall_{len(self.walls) + 1}",
            "from": [_r(a[0]), _r(a[1])],
            "to": [_r(b[0]), _r(b[1])],
            "thickness": thickness,
        }
        if material != "opaque":
            w["material"] = material
            self.glass_lines.append((a, b))
        self.walls.append(w)
        self.taken.append(LineString([a, b]).buffer(thickness / 2 + 0.05, cap_style="flat"))

    def door(self, at: Point, along: Point, width: float | None = None) -> float:
        """A door at ``at`` in a wall running along ``along`` (unit vector); keeps its approach
        free on both sides. Returns its width."""
        from shapely.geometry import Polygon

        w = width if width is not None else self.uniform(0.8, 1.2)
        self.doors.append({"at": [_r(at[0]), _r(at[1])], "width": _r(w)})
        ux, uy = along
        nx, ny = -uy, ux
        hw, depth = w / 2 + 0.3, 1.3
        corners = [
            (at[0] + sx * hw * ux + sy * depth * nx, at[1] + sx * hw * uy + sy * depth * ny)
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
        self.keep_free.append(Polygon(corners))
        return w

    def fits(self, poly: Any, gap: float = 0.05) -> bool:
        inside = self.interior().buffer(-0.03)
        if not inside.contains(poly):
            return False
        grown = poly.buffer(gap)
        return not any(grown.intersects(t) for t in self.taken) and not any(
            poly.intersects(k) for k in self.keep_free
        )

    def place(
        self,
        cls: str,
        shape: str,
        x: float,
        y: float,
        yaw: float,
        size: tuple[float, float, float],
        *,
        gap: float = 0.05,
        force: bool = False,
        **extra: Any,
    ) -> str | None:
        """Add an object when its footprint fits (inside, clear of others and of the keep-free
        zones); returns its id or None."""
        poly = footprint_box(x, y, yaw, size[0], size[1])
        if not force and not self.fits(poly, gap):
            return None
        oid = self.next_id(cls)
        o: dict[str, Any] = {
            "id": oid,
            "class": cls,
            "shape": shape,
            "pose": [_r(x), _r(y), _r(yaw)],
            "size": [_r(size[0]), _r(size[1]), _r(size[2])],
        }
        o.update(extra)
        self.objects.append(o)
        self.taken.append(poly)
        return oid

    def against_wall(
        self,
        room: Room,
        cls: str,
        shape: str,
        size: tuple[float, float, float],
        tries: int = 12,
        gap: float = 0.05,
        **extra: Any,
    ) -> str | None:
        """Place an object with its back to one of the room's walls."""
        x0, y0, x1, y1 = room.box
        length, depth, _ = size
        for _ in range(tries):
            side = int(self.rng.integers(4))
            if side in (0, 1):  # south / north wall: the object's length along x
                if x1 - x0 < length + 0.2:
                    continue
                x = self.uniform(x0 + length / 2 + 0.1, x1 - length / 2 - 0.1)
                y = y0 + depth / 2 + 0.08 if side == 0 else y1 - depth / 2 - 0.08
                yaw = 0.0
            else:
                if y1 - y0 < length + 0.2:
                    continue
                y = self.uniform(y0 + length / 2 + 0.1, y1 - length / 2 - 0.1)
                x = x0 + depth / 2 + 0.08 if side == 2 else x1 - depth / 2 - 0.08
                yaw = math.pi / 2
            oid = self.place(cls, shape, x, y, yaw, size, gap=gap, **extra)
            if oid is not None:
                return oid
        return None

    def anywhere(
        self,
        room: Room,
        cls: str,
        shape: str,
        size: tuple[float, float, float],
        margin: float = 0.4,
        tries: int = 20,
        yaw: float | None = None,
        **extra: Any,
    ) -> str | None:
        x0, y0, x1, y1 = room.box
        for _ in range(tries):
            x = self.uniform(x0 + margin, x1 - margin)
            y = self.uniform(y0 + margin, y1 - margin)
            a = yaw if yaw is not None else float(self.rng.choice([0.0, math.pi / 2]))
            oid = self.place(cls, shape, x, y, a, size, **extra)
            if oid is not None:
                return oid
        return None

    def desk_with_chair(self, room: Room) -> bool:
        size = (self.uniform(1.2, 1.6), self.uniform(0.6, 0.8), self.uniform(0.72, 0.76))
        oid = self.against_wall(room, "desk", "table", size, leg=0.05)
        if oid is None:
            return False
        d = self.objects[-1]
        x, y, yaw = d["pose"]
        # the chair in front of the desk, facing it (away from the wall)
        cx, cy = room.centre
        nx, ny = -math.sin(yaw), math.cos(yaw)
        if (cx - x) * nx + (cy - y) * ny < 0:
            nx, ny = -nx, -ny
        off = size[1] / 2 + 0.3
        self.place(
            "chair",
            "chair",
            x + nx * off,
            y + ny * off,
            math.atan2(-ny, -nx) + math.pi,
            (0.45, 0.45, 0.9),
        )
        return True

    def low_box(self, room: Room) -> str | None:
        size = (self.uniform(0.35, 0.5), self.uniform(0.25, 0.35), self.uniform(0.1, 0.16))
        return self.against_wall(room, "box", "box", size)

    def wall_shelf(self, room: Room) -> str | None:
        """A wall-mounted shelf whose underside is at 0.95-1.1 m: above the LiDAR, below the
        robot's top (a hanging obstacle)."""
        z = self.uniform(0.95, 1.1)
        size = (self.uniform(0.8, 1.2), 0.3, 0.3)
        return self.against_wall(room, "wall_shelf", "box", size, z=_r(z))

    # -- the document -------------------------------------------------------------------------
    def document(self) -> dict[str, Any]:
        room: dict[str, Any] = {"height": self.height, "wall_thickness": 0.15}
        if self.outline is not None:
            room["outline"] = [[_r(x), _r(y)] for x, y in self.outline]
        else:
            room["size"] = [_r(self.size[0]), _r(self.size[1])]
        if self.doors:
            room["doors"] = self.doors
        doc: dict[str, Any] = {"format": 1, "name": self.name, "room": room}
        if self.walls:
            doc["walls"] = self.walls
        if self.holes:
            doc["holes"] = self.holes
        doc["objects"] = self.objects
        return doc


def footprint_box(x: float, y: float, yaw: float, length: float, width: float) -> Any:
    """A shapely rectangle ``length`` x ``width`` centred on (x, y), turned by ``yaw``."""
    from shapely import affinity
    from shapely.geometry import box

    b = box(-length / 2, -width / 2, length / 2, width / 2)
    return affinity.translate(affinity.rotate(b, yaw, origin=(0, 0), use_radians=True), x, y)


# ----------------------------------------------------------------------------------------------
# Layouts


def _office(b: _Builder) -> None:
    la, wa = b.uniform(16, 24), b.uniform(7, 9)
    wb, lb = b.uniform(7, 9), b.uniform(7, 13)
    cw = b.uniform(1.8, 2.4)
    b.height = 2.8
    b.outline = [(0, 0), (la, 0), (la, wa), (wb, wa), (wb, wa + lb), (0, wa + lb)]
    b.size = (la, wa + lb)
    yc = wa - cw  # corridor H: y in [yc, wa], x in [wb - cw, la]
    xc = wb - cw  # corridor V: x in [xc, wb], y in [yc, wa + lb]
    b.rooms.append(Room("corridor_h", (xc, yc, la, wa), "corridor"))
    b.rooms.append(Room("corridor_v", (xc, wa, wb, wa + lb), "corridor"))
    # rooms south of corridor H
    n_s = int(b.rng.integers(1, 4))
    cuts = sorted(b.uniform(wb + 1.6, la - 3.5) for _ in range(n_s - 1))
    cuts = [c for i, c in enumerate(cuts) if i == 0 or c - cuts[i - 1] > 3.5]
    xs = [0.0, *cuts, la]
    n_v = int(b.rng.integers(1, 3)) if lb > 7.5 else 1
    glass_room = int(b.rng.integers(len(xs) - 1 + n_v))
    for i in range(len(xs) - 1):
        x0, x1 = xs[i], xs[i + 1]
        material = "glass" if i == glass_room else "opaque"
        b.wall((x0, yc), (x1, yc), material=material)
        if i > 0:
            b.wall((x0, 0.0), (x0, yc))
        lo = max(x0, xc) + 0.75
        dx = b.uniform(lo, max(lo, x1 - 0.75))
        b.door((dx, yc), (1.0, 0.0))
        b.rooms.append(Room(f"room_s{i + 1}", (x0, 0.0, x1, yc), "office"))
    # rooms west of corridor V
    ys = [yc, wa + lb]
    if n_v == 2:
        ys = [yc, b.uniform(yc + 3.5, wa + lb - 3.5), wa + lb]
    for j in range(len(ys) - 1):
        y0, y1 = ys[j], ys[j + 1]
        material = "glass" if len(xs) - 1 + j == glass_room else "opaque"
        b.wall((xc, y0), (xc, y1), material=material)
        if j > 0:
            b.wall((0.0, y0), (xc, y0))
        dy = b.uniform(max(y0, wa) + 0.75, y1 - 0.75)
        b.door((xc, dy), (0.0, 1.0))
        b.rooms.append(Room(f"room_v{j + 1}", (0.0, y0, xc, y1), "office"))
    offices = [r for r in b.rooms if r.kind == "office"]
    meeting = offices[int(b.rng.integers(len(offices)))]
    meeting.kind = "meeting"
    for r in offices:
        if r.kind == "meeting":
            x0, y0, x1, y1 = r.box
            w, d = min(2.4, (x1 - x0) - 2.4), min(1.1, (y1 - y0) - 2.4)
            if w > 1.2 and d > 0.7:
                cx, cy = r.centre
                if b.place("table", "table", cx, cy, 0.0, (w, d, 0.74), gap=0.6) is not None:
                    for k in range(int(b.rng.integers(2, 5))):
                        side = 1 if k % 2 else -1
                        b.place(
                            "chair",
                            "chair",
                            cx + (k // 2 - 0.5) * 0.7,
                            cy + side * (d / 2 + 0.3),
                            -side * math.pi / 2,
                            (0.45, 0.45, 0.9),
                        )
        else:
            area = (r.box[2] - r.box[0]) * (r.box[3] - r.box[1])
            for _ in range(max(1, min(4, int(area / 12)))):
                b.desk_with_chair(r)
        if b.rng.random() < 0.7:
            b.against_wall(r, "cabinet", "box", (b.uniform(0.8, 1.6), 0.42, b.uniform(1.1, 2.0)))
        if b.rng.random() < 0.6:
            b.against_wall(r, "bin", "cylinder", (0.3, 0.3, 0.5))
    b.low_box(offices[int(b.rng.integers(len(offices)))])
    for r in b.rng.permutation(len(offices))[:2]:
        if b.wall_shelf(offices[int(r)]) is not None:
            break
    corridor = b.rooms[0]
    b.against_wall(corridor, "plant", "cylinder", (0.45, 0.45, 1.1), tries=6)


def _warehouse(b: _Builder) -> None:
    w, h = b.uniform(26, 34), b.uniform(17, 22)
    b.size = (w, h)
    b.height = 6.0
    south = b.uniform(4.0, 5.0)  # staging area + main cross aisle
    north = b.uniform(2.6, 3.2)  # perimeter aisle
    b.rooms.append(Room("staging", (0, 0, w, south), "staging"))
    b.rooms.append(Room("north_aisle", (0, h - north, w, h), "aisle"))
    aisle = b.uniform(2.8, 3.4)
    depth = b.uniform(1.0, 1.2)
    beam = b.uniform(0.9, 1.2)
    rack_h = b.uniform(3.5, 5.0)
    rack_h = round(rack_h, 2)
    levels = [min(round(beam + k * (rack_h - 0.05 - beam) / 3, 2), rack_h) for k in range(4)]
    y0, y1 = south + 0.2, h - north - 0.2
    cross = b.rng.random() < 0.5 and y1 - y0 > 10  # a cross aisle halfway
    spans = [(y0, y1)]
    if cross:
        ym = b.uniform(y0 + 4.5, y1 - 4.5)
        spans = [(y0, ym - 1.3), (ym + 1.3, y1)]
        b.rooms.append(Room("cross_aisle", (0, ym - 1.3, w, ym + 1.3), "aisle"))
    x = 0.15
    rows: list[tuple[float, float]] = []  # (x0, x1) of each rack row
    first = True
    while True:
        d = depth if first or x + 2 * depth + aisle > w - 0.2 else 2 * depth
        if x + d > w - 0.15:
            break
        rows.append((x, x + d))
        x += d + aisle
        first = False
        if x > w - 0.5:
            break
    bays: list[tuple[float, float, float]] = []
    for rx0, rx1 in rows:
        for sy0, sy1 in spans:
            length = sy1 - sy0
            n_bays = max(1, int(length / 2.7))
            length = n_bays * 2.7
            cy = (sy0 + sy1) / 2
            cx = (rx0 + rx1) / 2
            b.place(
                "rack",
                "shelf",
                cx,
                cy,
                math.pi / 2,
                (length, rx1 - rx0, rack_h),
                force=True,
                levels=levels,
            )
            for k in range(n_bays):
                by = cy - length / 2 + 1.35 + k * 2.7
                bays.append((cx, by, rx1 - rx0))
    for rx0, rx1 in zip([r[1] for r in rows[:-1]], [r[0] for r in rows[1:]], strict=True):
        b.rooms.append(Room(f"aisle_{len(b.rooms)}", (rx0, y0, rx1, y1), "aisle"))
    # pallets in some bays, under the first beam (the LiDAR sees them, not the beam)
    for cx, by, d in bays:
        if b.rng.random() < 0.45:
            oid = b.next_id("pallet")
            b.objects.append(
                {
                    "id": oid,
                    "class": "pallet",
                    "shape": "box",
                    "pose": [_r(cx), _r(by), _r(math.pi / 2)],
                    "size": [1.2, _r(min(0.9, d - 0.2)), _r(b.uniform(0.6, beam - 0.15))],
                }
            )
    from shapely.geometry import box as sbox

    # a dock pit in the south wall's zone
    if b.rng.random() < 0.8:
        pw, pd = b.uniform(1.8, 2.4), b.uniform(1.0, 1.4)
        for _ in range(10):
            px = b.uniform(2.0, w - 2.0 - pw)
            poly = sbox(px, 0.06, px + pw, pd)
            if b.fits(poly.buffer(-0.02), gap=0.3):
                b.holes.append(
                    {
                        "id": f"pit_{len(b.holes) + 1}",
                        "outline": [
                            [_r(px), 0.06],
                            [_r(px + pw), 0.06],
                            [_r(px + pw), _r(pd)],
                            [_r(px), _r(pd)],
                        ],
                        "depth": 1.2,
                    }
                )
                b.taken.append(poly)
                break
    # staging area: loaded and empty pallets along the south wall, a lane kept free
    lane = Room("lane", (0.8, 1.6, w - 0.8, south - 0.8))
    b.keep_free.append(sbox(*lane.box))
    staging = b.rooms[0]
    for _ in range(int(b.rng.integers(4, 8))):
        loaded = b.rng.random() < 0.6
        size = (1.2, 1.0, b.uniform(1.0, 1.5)) if loaded else (1.2, 0.8, 0.14)
        xs = b.uniform(1.0, w - 1.0)
        b.place("pallet", "box", xs, size[1] / 2 + 0.1, 0.0, size, gap=0.15)
    # hanging obstacles: ducts and a hose reel over the edges, in the robot's height band
    for _ in range(int(b.rng.integers(1, 4))):
        z = b.uniform(0.95, 1.15)
        if b.rng.random() < 0.5:
            b.against_wall(staging, "duct", "box", (b.uniform(1.5, 3.0), 0.5, 0.4), z=_r(z))
        else:
            b.against_wall(staging, "hose_reel", "box", (0.6, 0.35, 0.6), z=_r(z))
    b.against_wall(b.rooms[1], "bin", "cylinder", (0.5, 0.5, 0.9))


def _classroom(b: _Builder) -> None:
    w, h = b.uniform(8.0, 11.0), b.uniform(5.5, 8.0)
    b.size = (w, h)
    b.height = 2.8
    door_x = b.uniform(w - 1.6, w - 0.6)
    b.door((door_x, 0.0), (1.0, 0.0), width=b.uniform(0.85, 1.1))
    # a glass office in a corner (north-east), reached through a gap
    gx = w - b.uniform(2.0, 2.6)
    gy = h - b.uniform(1.8, 2.2)
    b.wall((gx, gy), (gx, h), thickness=0.02, material="glass")
    office = Room("office", (gx, gy, w, h), "office")
    b.wall((gx + 1.0, gy), (w, gy), thickness=0.02, material="glass")
    from shapely.geometry import box as sbox

    b.keep_free.append(sbox(gx - 0.2, gy - 1.2, gx + 1.2, gy + 0.4))
    main = Room("classroom", (0, 0, w, h), "classroom")
    # the patrol visits the room's four quarters and the office
    for name, box in (
        ("south_west", (0, 0, gx / 2, h / 2)),
        ("south_east", (gx / 2, 0, w, gy)),
        ("north_east", (gx / 2, h / 2, gx, h)),
        ("north_west", (0, h / 2, gx / 2, h)),
    ):
        b.rooms.append(Room(name, box, "zone"))
    b.rooms.append(office)
    b.taken.append(sbox(gx, gy, w, h))
    b.keep_free.append(sbox(0, 0, 1.6, 1.6))
    cols = int(b.rng.integers(2, 4))
    rows = int(b.rng.integers(2, 3))
    tw, td = 1.2, 0.6
    xs = np.linspace(1.8, gx - 1.4, cols) if cols > 1 else np.array([w / 2])
    ys = np.linspace(1.9, min(gy, h - 1.0) - 0.9, rows) if rows > 1 else np.array([h / 2])
    for tx in xs:
        for ty in ys:
            tx2 = float(tx) + b.uniform(-0.15, 0.15)
            ty2 = float(ty) + b.uniform(-0.1, 0.1)
            if b.place("table", "table", tx2, ty2, 0.0, (tw, td, 0.75), gap=0.3) is None:
                continue
            b.place("chair", "chair", tx2, ty2 - td / 2 - 0.3, math.pi / 2, (0.45, 0.45, 0.9))
    b.place(
        "desk", "box", w - 1.7, min(2.4, gy - 1.0), 0.0, (1.4, 0.7, 0.75), gap=0.3
    ) or b.against_wall(main, "desk", "box", (1.4, 0.7, 0.75))
    b.against_wall(main, "cabinet", "box", (1.6, 0.4, 1.8))
    b.against_wall(main, "bin", "cylinder", (0.3, 0.3, 0.5))
    b.low_box(main)
    b.place("desk", "table", w - 0.5, h - 1.0, math.pi / 2, (1.2, 0.6, 0.75), gap=0.05)


def _corridor(b: _Builder) -> None:
    length = b.uniform(18.0, 30.0)
    cw = b.uniform(2.0, 3.0)
    ds, dn = b.uniform(3.0, 4.5), b.uniform(3.0, 4.5)
    b.size = (length, ds + cw + dn)
    b.height = 2.7
    yc0, yc1 = ds, ds + cw
    b.rooms.append(Room("corridor", (0, yc0, length, yc1), "corridor"))
    glass_done = False
    for side, (ry0, ry1, wall_y) in enumerate(((0.0, ds, yc0), (yc1, b.size[1], yc1))):
        x = 0.0
        k = 0
        while x < length - 0.5:
            rw = b.uniform(3.0, 5.0)
            x1 = min(length, x + rw)
            if length - x1 < 2.5:
                x1 = length
            glass = not glass_done and b.rng.random() < 0.35
            glass_done = glass_done or glass
            b.wall((x, wall_y), (x1, wall_y), material="glass" if glass else "opaque")
            if x > 0:
                b.wall((x, ry0), (x, ry1))
            b.door((b.uniform(x + 0.8, x1 - 0.8), wall_y), (1.0, 0.0))
            r = Room(f"room_{'sn'[side]}{k + 1}", (x, ry0, x1, ry1), "office")
            b.rooms.append(r)
            b.desk_with_chair(r)
            if b.rng.random() < 0.5:
                b.against_wall(r, "cabinet", "box", (b.uniform(0.8, 1.4), 0.42, 1.6))
            x = x1
            k += 1
    corridor = b.rooms[0]
    for _ in range(int(b.rng.integers(1, 3))):
        b.against_wall(corridor, "bench", "box", (1.5, 0.45, 0.45))
    b.against_wall(corridor, "extinguisher", "cylinder", (0.2, 0.2, 0.6))
    b.against_wall(corridor, "bin", "cylinder", (0.35, 0.35, 0.6))
    b.against_wall(corridor, "wall_cabinet", "box", (0.8, 0.3, 0.5), z=_r(b.uniform(0.9, 1.05)))
    offices = [r for r in b.rooms if r.kind == "office"]
    b.low_box(offices[int(b.rng.integers(len(offices)))])


LAYOUTS = {
    "office": _office,
    "warehouse": _warehouse,
    "classroom": _classroom,
    "corridor": _corridor,
}


# ----------------------------------------------------------------------------------------------
# Routes on the world's own ground truth


class _Planner:
    """A* on the clearance of a world's ground truth (0.1 m grid)."""

    def __init__(self, world: Any, resolution: float = 0.1) -> None:
        from scipy import ndimage

        from augmap.nav.astar import AStarConfig, AStarPlanner

        self.spec = world.grid_spec(resolution, margin=0.2)
        gt = world.ground_truth(self.spec)
        blocked = (gt.occupancy == 100) | ~gt.region
        self.clear = np.asarray(ndimage.distance_transform_edt(~blocked)) * resolution
        self.planner = AStarPlanner(AStarConfig(cost_weight=3.0, jump_points=False))
        self._costs: dict[float, npt.NDArray[np.uint8]] = {}

    def cost(self, clearance: float) -> npt.NDArray[np.uint8]:
        if clearance not in self._costs:
            c = np.where(
                self.clear < clearance,
                254,
                np.clip(200 * np.exp(-(self.clear - clearance) / 0.4), 0, 252),
            )
            self._costs[clearance] = c.astype(np.uint8)
        return self._costs[clearance]

    def connect(self, start: Point) -> None:
        """Remember where the robot starts: :meth:`reachable` is about that place."""
        self.start = start
        self._labels: dict[float, tuple[npt.NDArray[np.int32], int]] = {}

    def reachable(self, p: Point, clearance: float) -> bool:
        """Whether p is connected to the start through cells with at least this clearance."""
        from scipy import ndimage

        if clearance not in self._labels:
            lab, _ = ndimage.label(self.clear >= clearance)
            c = self.spec.world_to_cell([self.start])[0]
            self._labels[clearance] = (np.asarray(lab, dtype=np.int32), int(lab[c[1], c[0]]))
        lab, mine = self._labels[clearance]
        c = self.spec.world_to_cell([p])[0]
        return bool(self.spec.contains(c)[0]) and mine > 0 and int(lab[c[1], c[0]]) == mine

    def ok(self, p: Point, clearance: float) -> bool:
        c = self.spec.world_to_cell([p])[0]
        return bool(self.spec.contains(c)[0]) and self.clear[c[1], c[0]] >= clearance

    def path(self, a: Point, b: Point, clearance: float) -> list[Point] | None:
        from augmap.nav.astar import NoPathError, smooth_path

        cost = self.cost(clearance)
        try:
            p = self.planner.plan(cost, self.spec, a, b)
            p = smooth_path(p, cost, self.spec)
        except NoPathError:
            return None
        pts = [(float(x), float(y)) for x, y in p.points]
        pts[0], pts[-1] = a, b
        return pts

    def best_spot(self, box: Box, clearance: float, near: Point | None = None) -> Point | None:
        """The most open point of a box (clearance capped at 1.2 m), nearest its centre."""
        x0, y0, x1, y1 = box
        win = self.spec.window((x0, y0, x1, y1))
        if win.empty:
            return None
        sub = self.clear[win.slices]
        iy, ix = np.mgrid[win.iy0 : win.iy1, win.ix0 : win.ix1]
        xy = self.spec.cell_to_world(np.stack([ix.ravel(), iy.ravel()], axis=1))
        c = sub.ravel()
        cx, cy = near if near is not None else ((x0 + x1) / 2, (y0 + y1) / 2)
        score = np.minimum(c, 1.2) - 0.08 * np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)
        score[c < clearance] = -np.inf
        k = int(np.argmax(score))
        if not np.isfinite(score[k]):
            return None
        return float(xy[k, 0]), float(xy[k, 1])

    def viewpoints(self, box: Box, clearance: float, spacing: float) -> list[Point]:
        """Open points of a box on a lattice of ``spacing`` (the most open cell of each tile)."""
        x0, y0, x1, y1 = box
        nx = max(1, round((x1 - x0) / spacing))
        ny = max(1, round((y1 - y0) / spacing))
        out = []
        for i in range(nx):
            for j in range(ny):
                tile = (
                    x0 + (x1 - x0) * i / nx,
                    y0 + (y1 - y0) * j / ny,
                    x0 + (x1 - x0) * (i + 1) / nx,
                    y0 + (y1 - y0) * (j + 1) / ny,
                )
                p = self.best_spot(tile, clearance)
                if p is not None:
                    out.append(p)
        return out


def object_views(
    pl: _Planner, world: Any, box: Box, rings: tuple[float, ...] = (1.4, 2.0)
) -> list[tuple[Point, Point]]:
    """Places to look at the objects of a box from several sides (semantic coverage).

    Candidates lie on rings around each object (8 bearings), where the robot fits and sees the
    object's centre with nothing in between; a candidate, facing its object, also sees the
    other objects within 30 degrees of its heading between 0.8 and 3.5 m. Greedily, the
    candidate that adds the most (object, side) pairs is taken (sides: quarters of the bearing
    from the object) until every object is seen from two sides or nothing adds. Each view is
    (approach, view point): the robot drives the last 0.5 m towards the object.
    """
    import shapely
    from shapely.geometry import box as sbox

    area = sbox(*box)
    objs = [
        o
        for o in world.objects
        if o.material != "glass" and area.contains(_shp_point(o.pose.x, o.pose.y))
    ]
    if not objs:
        return []
    centres = np.array([[o.pose.x, o.pose.y] for o in objs])
    fps = [o.footprint().buffer(0.12) if not o.footprint().is_empty else None for o in objs]
    cands: list[tuple[Point, float]] = []  # (view point, heading)
    for o in objs:
        reach = max(o.size[0], o.size[1]) / 2
        for ring in rings:
            for k in range(8):
                a = k * math.pi / 4
                vp = (
                    o.pose.x + (reach + ring) * math.cos(a),
                    o.pose.y + (reach + ring) * math.sin(a),
                )
                if pl.ok(vp, ROBOT_CLEAR) and pl.reachable(vp, ROUTE_CLEAR):
                    cands.append((vp, a + math.pi))
    if not cands:
        return []
    blocked = pl.clear <= 0.0

    def sees(vp: Point, heading: float) -> list[int]:
        out = []
        for i, (cx, cy) in enumerate(centres):
            d = math.hypot(cx - vp[0], cy - vp[1])
            bearing = math.atan2(cy - vp[1], cx - vp[0])
            off = abs((bearing - heading + math.pi) % (2 * math.pi) - math.pi)
            if not (0.8 <= d <= 3.5 + max(objs[i].size[:2]) / 2) or off > math.radians(30):
                continue
            n = max(2, int(d / 0.05))
            t = np.linspace(0.0, 1.0, n)
            px = vp[0] + t * (cx - vp[0])
            py = vp[1] + t * (cy - vp[1])
            if fps[i] is not None:
                keep = ~shapely.contains_xy(fps[i], px, py)
                px, py = px[keep], py[keep]
            cells = pl.spec.world_to_cell(np.stack([px, py], axis=1))
            ok = pl.spec.contains(cells)
            if ok.all() and not blocked[cells[:, 1], cells[:, 0]].any():
                out.append(i)
        return out

    def side(i: int, vp: Point) -> int:
        a = math.atan2(vp[1] - centres[i, 1], vp[0] - centres[i, 0])
        return int(((a + math.pi / 4) % (2 * math.pi)) // (math.pi / 2))

    cover = [{(i, side(i, vp)) for i in sees(vp, h)} for vp, h in cands]
    have: set[tuple[int, int]] = set()
    sides_of = [0] * len(objs)
    chosen: list[int] = []
    while True:
        gains = [sum(1 for i, sd in c if (i, sd) not in have and sides_of[i] < 2) for c in cover]
        k = int(np.argmax(gains))
        if gains[k] == 0:
            break
        chosen.append(k)
        for i, sd in cover[k]:
            if (i, sd) not in have and sides_of[i] < 2:
                have.add((i, sd))
                sides_of[i] += 1
    views = []
    for k in chosen:
        vp, h = cands[k]
        back = (vp[0] - 0.5 * math.cos(h), vp[1] - 0.5 * math.sin(h))
        if pl.ok(back, ROUTE_CLEAR) and pl.reachable(back, ROUTE_CLEAR):
            views.append((back, vp))
        else:
            views.append((vp, vp))
    return views


def _shp_point(x: float, y: float) -> Any:
    from shapely.geometry import Point

    return Point(x, y)


def _tour(points: list[Point], start: Point) -> list[Point]:
    """Nearest-neighbour order of points from a start."""
    left = list(points)
    out: list[Point] = []
    cur = start
    while left:
        k = int(np.argmin([math.hypot(p[0] - cur[0], p[1] - cur[1]) for p in left]))
        cur = left.pop(k)
        out.append(cur)
    return out


def _join(pl: _Planner, points: list[Point], clearance: float) -> list[Point] | None:
    """One polyline through the points, each leg planned on the clearance."""
    out: list[Point] = [points[0]]
    for a, b in itertools.pairwise(points):
        leg = pl.path(a, b, clearance)
        if leg is None:
            return None
        out.extend(leg[1:])
    return out


def _simplify(points: list[Point], tol: float = 0.05) -> list[Point]:
    from shapely.geometry import LineString

    if len(points) < 3:
        return points
    ls = LineString(points).simplify(tol)
    return [(float(x), float(y)) for x, y in ls.coords]


def _rounded(points: list[Point]) -> list[list[float]]:
    return [[_r(x), _r(y)] for x, y in points]


def _routes(b: _Builder, doc: dict[str, Any]) -> dict[str, Any] | None:
    out = _routes_or_reason(b, doc)
    if isinstance(out, str):
        b.failure = out
        return None
    return out


def _routes_or_reason(b: _Builder, doc: dict[str, Any]) -> dict[str, Any] | str:
    """Robot start, exploration and patrol routes, the wearer's walk, people and vehicles,
    changes and edits; None when some room cannot be reached."""
    from augmap.sim.world import parse_world

    world = parse_world(doc, f"<generated {b.kind} {b.seed}>")
    pl = _Planner(world)
    spots: list[tuple[Room, Point]] = []
    for r in b.rooms:
        p = pl.best_spot(r.box, ROBOT_CLEAR + 0.1)
        if p is None:
            p = pl.best_spot(r.box, ROBOT_CLEAR)
        if p is None:
            return f"no open spot in {r.name}"
        spots.append((r, p))
    start = spots[0][1]
    pl.connect(start)
    # every place reachable from the start
    for r, p in spots[1:]:
        if not pl.reachable(p, ROUTE_CLEAR):
            return f"{r.name} cannot be reached"
    # patrol: a loop through every room's spot
    order = _tour([p for _, p in spots[1:]], start)
    patrol = [start, *order]
    # exploration: every room, on a lattice of viewpoints, rooms in patrol order
    spacing = 5.0 if b.kind == "warehouse" else 3.5
    explore_pts: list[Point] = []
    cur = start
    rooms_in_order = [spots[0][0]] + [next(r for r, q in spots if q == p) for p in order]
    for r in rooms_in_order:
        vps = [p for p in pl.viewpoints(r.box, ROBOT_CLEAR + 0.05, spacing)]
        views = object_views(pl, world, r.box)
        # a view is driven up to, facing the object: (approach, view point) stay together
        units: list[list[Point]] = [[p] for p in vps] + [[a, v] for a, v in views]
        left = [u for u in units if all(pl.reachable(q, ROUTE_CLEAR) for q in u)]
        while left:
            k = int(np.argmin([math.hypot(u[0][0] - cur[0], u[0][1] - cur[1]) for u in left]))
            u = left.pop(k)
            explore_pts.extend(u)
            cur = u[-1]
    # back to the start at the end: the SLAM closes the loop on the first scans it mapped
    explore = _join(pl, [start, *explore_pts, start], ROUTE_CLEAR)
    if explore is None:
        return "no exploration route"
    explore = _simplify(explore)
    # the wearer walks every room too (a person's clearance), starting near the robot
    wearer_pts: list[Point] = []
    cur = start
    for r in rooms_in_order:
        vps = pl.viewpoints(r.box, PERSON_CLEAR + 0.1, spacing + 0.8)
        vps = _tour(vps, cur) if vps else []
        wearer_pts.extend(vps)
        if vps:
            cur = vps[-1]
    wearer_pts = [p for p in wearer_pts if pl.reachable(p, PERSON_CLEAR)]
    walk = _join(pl, [start, *wearer_pts], PERSON_CLEAR)
    if walk is None:
        return "no walk for the wearer"
    doc["robot"] = {
        "start": [_r(start[0]), _r(start[1]), 0.0],
        "radius": ROBOT_RADIUS,
        "explore": _rounded(explore[1:]),
        "patrol": _rounded(patrol),
    }
    doc["hmd"] = {"path": _rounded(_simplify(walk)), "speed": 0.7, "start": 0.0}
    people = _people(b, pl, spots, patrol)
    if people is None:
        return "no pedestrian routes"
    doc["people"] = people
    vehicles = _vehicles(b, pl)
    if vehicles:
        doc["vehicles"] = vehicles
    doc["changes"] = _changes(b, pl, world, patrol)
    doc["edits"] = _edits(b, world)
    return doc


def _people(
    b: _Builder, pl: _Planner, spots: list[tuple[Room, Point]], patrol: list[Point]
) -> list[dict[str, Any]] | None:
    """Pedestrians whose routes cross: between rooms through the corridors and aisles."""
    from shapely.geometry import LineString

    n = {
        "office": 3,
        "warehouse": int(b.rng.integers(3, 6)),
        "classroom": int(b.rng.integers(2, 4)),
    }
    count = n.get(b.kind, int(b.rng.integers(3, 5)))
    out: list[dict[str, Any]] = []
    lines: list[Any] = [LineString(patrol + patrol[:1])]
    names = "student" if b.kind == "classroom" else "person"
    for k in range(count):
        best: tuple[int, list[Point]] | None = None
        for _ in range(12):
            if b.kind == "classroom":
                box = (0.0, 0.0, b.size[0], b.size[1])
                a = pl.best_spot(_tile(b, box), PERSON_CLEAR)
                c = pl.best_spot(_tile(b, box), PERSON_CLEAR)
            else:
                i, j = b.rng.choice(len(spots), 2, replace=False)
                a = pl.best_spot(_tile(b, spots[int(i)][0].box), PERSON_CLEAR)
                c = pl.best_spot(_tile(b, spots[int(j)][0].box), PERSON_CLEAR)
            if a is None or c is None or math.hypot(a[0] - c[0], a[1] - c[1]) < 3.0:
                continue
            path = pl.path(a, c, PERSON_CLEAR)
            if path is None:
                continue
            path = _simplify(path)
            ls = LineString(path)
            crossings = sum(1 for other in lines if ls.intersects(other))
            if best is None or crossings > best[0]:
                best = (crossings, path)
            if crossings >= min(2, len(lines)):
                break
        if best is None:
            return None
        lines.append(LineString(best[1]))
        out.append(
            {
                "id": f"{names}_{k + 1}",
                "path": _rounded(best[1]),
                "speed": _r(b.uniform(1.0, 1.4)),
                "start": _r(b.uniform(1.0, 12.0)),
                "mode": "pingpong",
                "radius": _r(b.uniform(0.2, 0.27)),
            }
        )
    return out


def _tile(b: _Builder, box: Box) -> Box:
    """A random third of a box (a place inside it)."""
    x0, y0, x1, y1 = box
    u, v = b.uniform(0.0, 2.0 / 3.0), b.uniform(0.0, 2.0 / 3.0)
    wx, wy = (x1 - x0) / 3, (y1 - y0) / 3
    return (
        x0 + u * 3 * wx / 2,
        y0 + v * 3 * wy / 2,
        x0 + u * 3 * wx / 2 + wx,
        y0 + v * 3 * wy / 2 + wy,
    )


def _vehicles(b: _Builder, pl: _Planner) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    if b.kind == "warehouse":
        w, _ = b.size
        lanes = [r for r in b.rooms if r.name in ("staging", "north_aisle", "cross_aisle")]
        for k in range(int(b.rng.integers(1, 3))):
            r = lanes[k % len(lanes)]
            size = (2.3, 1.1, 2.1)
            clear = math.hypot(size[0] / 2, size[1] / 2) * 0.6 + 0.25
            y = pl.best_spot((2.0, r.box[1], 4.0, r.box[3]), clear)
            y2 = pl.best_spot((w - 4.0, r.box[1], w - 2.0, r.box[3]), clear)
            if y is None or y2 is None:
                continue
            path = pl.path(y, y2, clear)
            if path is None:
                continue
            out.append(
                {
                    "id": f"forklift_{k + 1}",
                    "class": "forklift",
                    "path": _rounded(_simplify(path, 0.15)),
                    "speed": _r(b.uniform(1.2, 1.8)),
                    "start": _r(b.uniform(3.0, 15.0)),
                    "size": list(size),
                }
            )
    elif b.kind == "corridor" and b.rng.random() < 0.5:
        r = b.rooms[0]
        size = (1.1, 0.6, 1.1)
        a = pl.best_spot((r.box[0] + 0.5, r.box[1], r.box[0] + 2.5, r.box[3]), 0.5)
        c = pl.best_spot((r.box[2] - 2.5, r.box[1], r.box[2] - 0.5, r.box[3]), 0.5)
        if a is not None and c is not None:
            path = pl.path(a, c, 0.5)
            if path is not None:
                out.append(
                    {
                        "id": "cart_1",
                        "class": "cart",
                        "path": _rounded(_simplify(path, 0.15)),
                        "speed": 0.8,
                        "start": _r(b.uniform(5.0, 20.0)),
                        "size": list(size),
                    }
                )
    return out


def _changes(b: _Builder, pl: _Planner, world: Any, patrol: list[Point]) -> list[dict[str, Any]]:
    """A moved object, an object left in the robot's way, a removed one."""
    out: list[dict[str, Any]] = []
    movable = [o for o in world.objects if o.cls in ("chair", "bin", "pallet", "plant", "bench")]
    small = [o for o in movable if o.cls in ("chair", "bin", "plant") or o.size[2] > 0.5]
    if small:
        o = small[int(b.rng.integers(len(small)))]
        for _ in range(20):
            x = o.pose.x + b.uniform(-1.2, 1.2)
            y = o.pose.y + b.uniform(-1.2, 1.2)
            if math.hypot(x - o.pose.x, y - o.pose.y) < 0.6:
                continue
            if pl.ok((x, y), max(o.size[0], o.size[1]) / 2 + 0.5):
                out.append(
                    {
                        "time": _r(b.uniform(20, 35)),
                        "action": "move",
                        "object": o.id,
                        "pose": [_r(x), _r(y), _r(b.uniform(-math.pi, math.pi))],
                    }
                )
                break
    # something left on the floor in the robot's way: on a leg of the patrol
    left = {
        "warehouse": ("pallet", (1.2, 0.8, 0.14)),
        "office": ("box", (0.5, 0.4, 0.3)),
        "corridor": ("box", (0.5, 0.4, 0.3)),
        "classroom": ("bag", (0.35, 0.25, 0.4)),
    }[b.kind]
    for _ in range(30):
        i = int(b.rng.integers(len(patrol)))
        a, c = patrol[i], patrol[(i + 1) % len(patrol)]
        path = pl.path(a, c, ROUTE_CLEAR)
        if path is None or len(path) < 2:
            continue
        from shapely.geometry import LineString

        ls = LineString(path)
        if ls.length < 4.0:
            continue
        q = ls.interpolate(b.uniform(0.35, 0.65), normalized=True)
        size = left[1]
        if not pl.ok((q.x, q.y), max(size[0], size[1]) / 2 + 0.05):
            continue
        # the robot must still be able to go around it
        out.append(
            {
                "time": _r(b.uniform(35, 55)),
                "action": "add",
                "object": {
                    "id": f"{left[0]}_left",
                    "class": left[0],
                    "shape": "box",
                    "pose": [_r(q.x), _r(q.y), _r(b.uniform(-0.4, 0.4))],
                    "size": [_r(v) for v in size],
                },
            }
        )
        break
    removable = [o for o in world.objects if o.cls in ("bin", "plant", "pallet", "box")]
    removable = [o for o in removable if not out or o.id != out[0].get("object")]
    if removable:
        o = removable[int(b.rng.integers(len(removable)))]
        out.append({"time": _r(b.uniform(55, 75)), "action": "remove", "object": o.id})
    return out


def _edits(b: _Builder, world: Any) -> list[dict[str, Any]]:
    """What the wearer draws: every glass wall and partition, and every hole in the floor."""
    out: list[dict[str, Any]] = []
    t = 10.0
    # the glass walls as built: with their door gaps (a line drawn over a door would close it)
    glass = [(w.start, w.end) for w in world.walls() if w.material == "glass" and w.z == 0.0]
    for a, c in glass:
        out.append(
            {
                "op": "line",
                "action": "occupy",
                "points": _rounded([a, c]),
                "thickness": 0.05,
                "author": "wearer",
                "time": _r(t),
            }
        )
        t += 10.0
    for h in world.holes:
        out.append(
            {
                "op": "polygon",
                "action": "keepout",
                "points": _rounded([(x, y) for x, y in h.outline]),
                "author": "wearer",
                "time": _r(t),
            }
        )
        t += 10.0
    return out


def generate(kind: str, seed: int) -> dict[str, Any]:
    """A world document (a dict in the world-file format) of a kind from a seed."""
    if kind not in KINDS:
        raise InputError(f"--kind: unknown world kind {kind!r} (known: {', '.join(KINDS)})")
    if seed < 0:
        raise InputError(f"--seed: must be >= 0, got {seed}")
    reasons: list[str] = []
    for attempt in range(40):
        rng = np.random.default_rng([seed, KINDS.index(kind), attempt])
        b = _Builder(kind, seed, rng, f"{kind}_{seed}")
        LAYOUTS[kind](b)
        doc = _routes(b, b.document())
        if doc is not None:
            return doc
        reasons.append(b.failure)
    raise InputError(
        f"could not lay out a {kind} world for seed {seed} ({'; '.join(sorted(set(reasons)))})"
    )


def world_yaml(doc: dict[str, Any]) -> str:
    """The YAML text of a world document (lists of numbers on one line)."""

    class _Dumper(yaml.SafeDumper):
        pass

    def seq(dumper: yaml.SafeDumper, data: list[Any]) -> Any:
        flow = all(not isinstance(v, dict | list) for v in data) or all(
            isinstance(v, list) and all(not isinstance(u, dict | list) for u in v) for v in data
        )
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)

    _Dumper.add_representer(list, seq)
    head = (
        f"# Generated by `augmap world generate --kind {doc['name'].rsplit('_', 1)[0]} "
        f"--seed {doc['name'].rsplit('_', 1)[1]}`; format: docs/world-format.md\n"
    )
    return head + yaml.dump(doc, Dumper=_Dumper, sort_keys=False, width=100)


def write_world(kind: str, seed: int, out: str | Path) -> Path:
    """Generate a world and write it as YAML; returns the path."""
    doc = generate(kind, seed)
    p = Path(out)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(world_yaml(doc), encoding="utf-8")
    return p
